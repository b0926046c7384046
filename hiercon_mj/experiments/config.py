"""The experiment file: one TOML document, one frozen :class:`Experiment`.

Sections (each a dataclass owned by its layer)::

    name = "thesis_ch7"          # free text
    description = "..."
    [workspace]  → hiercon_mj.planning.config.WorkspaceConfig
    [spec]       → hiercon_mj.planning.config.SpecConfig
    [planning]   → hiercon_mj.planning.config.PlanningConfig
    [[robots]]   → hiercon_mj.planning.config.RobotConfig (one table per robot)
    [mpc]        → hiercon_mj.mpc.config.MpcConfig
    [tracking]   → hiercon_mj.tracking.config.TrackingConfig
    [sim]        → hiercon_mj.sim.config.SimConfig
    [run]        → hiercon_mj.runtime.config.RunConfig
    [lab]        → hiercon_mj.drivers.lab.LabConfig (robot addresses, mocap, safety; only for --driver lab)

Unknown keys and wrong types are :class:`~hiercon_mj.errors.ConfigError` naming the dotted key.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from hiercon_mj.config import field, from_mapping, read_toml, to_mapping
from hiercon_mj.drivers.lab import LabConfig
from hiercon_mj.errors import ConfigError
from hiercon_mj.mpc.config import MpcConfig
from hiercon_mj.planning.config import PlanningConfig, RobotConfig, SpecConfig, WorkspaceConfig
from hiercon_mj.runtime.config import RunConfig
from hiercon_mj.sim.config import SimConfig
from hiercon_mj.tracking.config import TrackingConfig


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A whole experiment: workspace, specification, team, and every layer's parameters."""

    name: str = field(doc="experiment name (used for run directories)")
    robots: tuple[RobotConfig, ...] = field(doc="the team, in proposition-index order (robot 1 first)")
    description: str = field("", doc="free text")
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig, doc="the cell partition")
    spec: SpecConfig = field(default_factory=SpecConfig, doc="the LTL specification")
    planning: PlanningConfig = field(default_factory=PlanningConfig, doc="lasso search options")
    mpc: MpcConfig = field(default_factory=MpcConfig, doc="middle layer")
    tracking: TrackingConfig = field(default_factory=TrackingConfig, doc="bottom layer")
    sim: SimConfig = field(default_factory=SimConfig, doc="MuJoCo knobs")
    run: RunConfig = field(default_factory=RunConfig, doc="run options")
    lab: LabConfig | None = field(None, doc="lab deployment: radio addresses, mocap, safety (--driver lab)")

    def __post_init__(self) -> None:
        if not self.robots:
            raise ValueError("`robots` must list at least one robot")
        names = [r.name for r in self.robots]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"robot names must be unique, {dup[0]!r} appears twice")

    def replace(self, **changes: Any) -> Experiment:
        """A copy with top-level fields replaced (``exp.replace(run=...)``)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain form (round-trips through :func:`experiment_from_dict`)."""
        return to_mapping(self)


def experiment_from_dict(data: dict[str, Any]) -> Experiment:
    """Build and validate an :class:`Experiment` from a parsed TOML document."""
    return from_mapping(Experiment, data)


def load_experiment(path: str | Path) -> Experiment:
    """Read an experiment TOML file.

    Raises:
        ConfigError: the file is missing, is not valid TOML (with line and column), or does not match
            the schema (the dotted key is named).
    """
    path = Path(path)
    data = read_toml(path, what="experiment file")
    try:
        return experiment_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def apply_overrides(exp: Experiment, overrides: dict[str, Any]) -> Experiment:
    """A copy of ``exp`` with dotted-key overrides applied (``{"tracking.kp": 12.0}``), revalidated.

    Used by sweeps and CLI flags. Raises :class:`ConfigError` naming an unknown key.
    """
    data = exp.to_dict()
    for key, value in overrides.items():
        parts = key.split(".")
        node: Any = data
        for i, part in enumerate(parts[:-1]):
            if part == "robots" or isinstance(node, list):
                raise ConfigError(f"override `{key}`: cannot address inside arrays")
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override `{key}`: `{'.'.join(parts[: i + 1])}` is not a table")
        node[parts[-1]] = value
    return experiment_from_dict(data)
