"""Config sections of the top layer: ``[workspace]``, ``[spec]``, ``[planning]``, ``[[robots]]``.

Owned by the planning layer; see :mod:`hiercon_mj.experiment` for the whole experiment file.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class CellConfig:
    """One convex cell of a general partition (``[[workspace.cells]]``)."""

    name: str = field(doc="unique cell name, e.g. 'c11'")
    vertices: tuple[tuple[float, float], ...] = field(doc="polygon vertices [m], any order (convex hull)")
    label: str | None = field(None, doc="at most one atomic proposition, e.g. 'b'")


@dataclasses.dataclass(frozen=True)
class WorkspaceConfig:
    """The workspace partition: a grid of c_ij cells, or explicit convex cells."""

    type: Literal["grid", "cells"] = field("grid", doc="'grid' (rows × cols squares) or 'cells' (explicit)")
    rows: int = field(4, doc="grid rows, along y (i in c_ij)")
    cols: int = field(5, doc="grid columns, along x (j in c_ij)")
    cell_size: float = field(0.25, doc="grid cell edge [m]")
    origin: tuple[float, float] = field((0.0, 0.0), doc="outer corner of c11 [m]")
    labels: dict[str, str] = field(default_factory=dict, doc="cell name → proposition (grid)")
    cells: tuple[CellConfig, ...] = field((), doc="explicit cells (type = 'cells')")


@dataclasses.dataclass(frozen=True)
class SpecConfig:
    """The LTL specification, in Spot's syntax, over (robot-indexed) propositions."""

    formula: str | None = field(None, doc="LTL formula text")
    hoa_file: str | None = field(None, doc="a Büchi automaton in HOA format instead of a formula")
    deterministic: bool = field(False, doc="ask Spot for a deterministic automaton")


@dataclasses.dataclass(frozen=True)
class PlanningConfig:
    """Options of the optimal lasso search."""

    beta: float = field(1.0, doc="weight of the suffix cost: cost = prefix + beta * suffix")
    cost: Literal["moves", "distance"] = field("moves", doc="edge cost: 1 per move, or metres between centres")
    forbid_collisions: bool = field(True, doc="teams: no two robots in one cell")
    forbid_swaps: bool = field(True, doc="teams: no two robots swapping cells in one move")
    check_transitions: bool = field(True, doc="remove transitions that fail the MPC's N-step reachability check")


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """One robot of the team (``[[robots]]``)."""

    name: str = field(doc="unique robot name; propositions are indexed by position: b_1 for the first robot")
    start: tuple[float, float] = field(doc="start position [m]")
    heading: float = field(0.0, doc="start heading [rad]")
    preset: str | None = field(None, doc="sim robot preset ('nominal', 'worn', or a calibrated preset file)")
