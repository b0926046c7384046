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
    vertices: tuple[tuple[float, float], ...] = field(unit="m", doc="polygon vertices [m], any order (convex hull)")
    label: str | None = field(None, doc="at most one atomic proposition, e.g. 'b'")


@dataclasses.dataclass(frozen=True)
class WorkspaceConfig:
    """The workspace partition: a grid of c_ij cells, or explicit convex cells."""

    type: Literal["grid", "cells"] = field("grid", doc="'grid' (rows × cols squares) or 'cells' (explicit)")
    rows: int = field(4, unit="count", doc="grid rows, along y (i in c_ij)")
    cols: int = field(5, unit="count", doc="grid columns, along x (j in c_ij)")
    cell_size: float = field(0.25, unit="m", doc="grid cell edge [m]")
    origin: tuple[float, float] = field((0.0, 0.0), unit="m", doc="outer corner of c11 [m]")
    labels: dict[str, str] = field(default_factory=dict, doc="cell name → proposition (grid)")
    cells: tuple[CellConfig, ...] = field((), doc="explicit cells (type = 'cells')")
    region: tuple[tuple[float, float], ...] = field(
        (), unit="m",
        doc="type 'cells': outer boundary vertices [m] in order (concave allowed); empty: the cells' convex hull"
    )
    holes: tuple[tuple[tuple[float, float], ...], ...] = field(
        (), unit="m", doc="type 'cells': polygons [m] cut out of the region (obstacles), vertices in order"
    )
    obstacles: tuple[str, ...] = field((), doc="type 'grid': cells cut out of the grid (walls, pillars, notches)")


@dataclasses.dataclass(frozen=True)
class SpecConfig:
    """The LTL specification, in Spot's syntax, over (robot-indexed) propositions."""

    formula: str | None = field(None, doc="LTL formula text")
    hoa_file: str | None = field(None, doc="a Büchi automaton in HOA format instead of a formula")
    deterministic: bool = field(False, doc="ask Spot for a deterministic automaton")


@dataclasses.dataclass(frozen=True)
class PlanningConfig:
    """Options of the optimal lasso search."""

    beta: float = field(1.0, unit="-", doc="weight of the suffix cost: cost = prefix + beta * suffix")
    cost: Literal["moves", "distance"] = field("moves", doc="edge cost: 1 per move, or metres between centres")
    objective: Literal["lasso", "anchor"] = field(
        "lasso",
        doc="'lasso': the prefix may enter the cycle anywhere (the spec's optimum); 'anchor': the prefix ends"
        " at an accepting state where the cycle starts (P_MAS_TG, LOMAP, the thesis)",
    )
    laps: int | Literal["auto"] = field(
        "auto",
        unit="laps", doc="'lasso': passes of the cycle the automaton's run may take before it repeats (the optimum over"
        " team lassos whose run settles within them); 'auto': automaton states - 1 where the lap product"
        " fits (every run of one-lap period); 0: product lassos only",
    )
    forbid_collisions: bool = field(True, doc="teams: no two robots in one cell")
    forbid_swaps: bool = field(
        True, doc="teams: no robots swapping cells or following each other around a cycle in one move (a rotation)"
    )
    check_transitions: bool = field(True, doc="remove transitions that fail the MPC's N-step reachability check")
    engine: Literal["auto", "dense", "explicit", "tensor", "decompose", "cpsat"] = field(
        "auto", doc="planner engine (hiercon_mj.planning.Planner): 'auto' picks by the product's size"
    )
    time_limit: float = field(
        10.0,
        unit="s", doc="budget of the 'decompose' and 'cpsat' engines in CP-SAT deterministic time (units of roughly one"
        " second of one core on CP-SAT's reference machine; a loaded or slower machine takes longer, the plan"
        " is the same); a wall-clock safety stop at 10 x this + 30 s is reported in the plan when it fires",
    )
    gap_goal: float = field(
        0.0, unit="1",
        doc="'decompose' and 'cpsat': stop once cost / lower_bound - 1 <= gap_goal (0: prove the optimum)"
    )

    def __post_init__(self) -> None:
        if self.laps != "auto" and (isinstance(self.laps, bool) or not isinstance(self.laps, int) or self.laps < 0):
            raise ValueError(f"`laps` must be 'auto' or an integer >= 0, got {self.laps!r}")
        if not self.time_limit > 0:
            raise ValueError(f"`time_limit` must be positive, got {self.time_limit!r}")
        if not self.gap_goal >= 0:
            raise ValueError(f"`gap_goal` must be >= 0, got {self.gap_goal!r}")


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """One robot of the team (``[[robots]]``)."""

    name: str = field(doc="unique robot name; propositions are indexed by position: b_1 for the first robot")
    start: tuple[float, float] = field(unit="m", doc="start position [m]")
    heading: float = field(0.0, unit="rad", doc="start heading [rad]")
    preset: str | None = field(None, doc="sim robot preset ('nominal', 'worn', or a calibrated preset file)")
