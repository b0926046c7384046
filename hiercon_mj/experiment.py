"""The experiment schema: one TOML document, one frozen :class:`Experiment` (and the ``[run]`` section).

This module sits above the layers and the drivers and below the runtime: it composes every layer's config
and imports no runtime, experiments, viz or command code, and no driver implementation (the lab section is
:mod:`hiercon_mj.drivers.lab_config`, plain dataclasses; ``run.driver`` is checked against
:mod:`hiercon_mj.drivers.registry`).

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
    [run]        → RunConfig (here; re-exported as hiercon_mj.runtime.config.RunConfig)
    [lab]        → hiercon_mj.drivers.lab_config.LabConfig (robot addresses, mocap, safety; only for --driver lab)

Unknown keys and wrong types are :class:`~hiercon_mj.errors.ConfigError` naming the dotted key.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Literal

from hiercon_mj.config import field, from_mapping, read_toml, to_mapping
from hiercon_mj.drivers.lab_config import LabConfig
from hiercon_mj.drivers.registry import driver_names
from hiercon_mj.errors import ConfigError
from hiercon_mj.mpc.config import MpcConfig
from hiercon_mj.planning.config import PlanningConfig, RobotConfig, SpecConfig, WorkspaceConfig
from hiercon_mj.sim.config import SimConfig
from hiercon_mj.tracking.config import TrackingConfig


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Run-time options of the hierarchy loop (see :mod:`hiercon_mj.runtime.hierarchy`)."""

    driver: str = field(
        "mujoco", doc="which driver runs the robots: a name in hiercon_mj.drivers.registry (ideal, mujoco, lab)")
    laps: int | None = field(1, unit="laps", doc="stop after this many completed suffix cycles (None: no lap limit)")
    duration: float | None = field(
        None, unit="s", doc="stop after this much driver time [s], at the first middle-layer period at or after it "
        "(None: no time limit)")
    seed: int = field(0, unit="-", doc="seed of every random process")
    estimator: Literal["passthrough", "ekf"] = field(
        "passthrough", doc="state estimator between observation and control ('ekf': the noise model of "
        "[lab] ekf when the experiment has a [lab] section, else the EKF's defaults)")
    estimator_period: float | None = field(
        None, unit="s", doc="estimator period [s]; a multiple of the driver's observation period (None: equal to it)"
    )
    mid_state: Literal["model", "measured"] = field(
        "model",
        doc="mid-level state the MPC starts from each period: 'model' = the double integrator's own state "
        "(the abstraction; P1 keeps the plant within delta of it), 'measured' = the estimated position with "
        "the model's velocity (thesis ch. 8 hardware style; P1 then only measures the deviation between "
        "samples, since the mid-level signal is the sampled plant)",
    )
    completion_margin: float | None = field(
        None, unit="m", doc="a transition is complete when the plant is this deep [m] (L-inf) in the target cell "
        "(None: delta) and the mid-level state is in C_pj",
    )
    goto_lookahead: int = field(
        1, unit="periods", doc="hardware mode: the destination is the MPC's predicted position this many periods ahead"
    )
    p1_epsilon: float | None = field(None, unit="m", doc="P1's epsilon at the samples t = kT [m] (None: delta)")
    exclusive_cells: bool = field(
        True, doc="teams: a robot holds in its cell while its next cell is still occupied by another robot"
    )
    max_time: float = field(1800.0, unit="s", doc="driver time [s] after which a run that has not finished times out")
    transition_timeout: float = field(
        120.0, unit="s", doc="driver time [s] one plan step may take before the run ends as stalled"
    )
    max_replans: int = field(20, unit="count", doc="replans allowed before the run ends as unrecoverable")
    start_assumption: bool = field(
        True, doc="thesis mode: a move does not start until the bottom layer's start condition A1.start holds "
        "(the plant at rest when x_m is, the Lyapunov certificate within the tube; hiercon_mj.tracking.start); "
        "false: moves start when the plan says (A1.start is still monitored)")
    order_moves: bool = field(
        True, doc="teams: a robot whose move, completed before the other robots' moves of the same plan step, "
        "would give a letter the automaton rejects waits until they have moved (the realised word is "
        "interleaved; e.g. G !(a_1 & a_2) then holds at every instant)")
    team_execution: Literal["lockstep", "async"] = field(
        "lockstep", doc="teams: 'lockstep' = the team advances when every robot has completed its move; "
        "'async' = each robot follows its own cell sequence and waits only at the plan's coupling points "
        "(hiercon_mj.planning.coupling: barriers where phi needs the team's configuration jointly) and where "
        "another robot must pass a cell first; a plan whose coupling check fails runs in lock-step (the reason "
        "is in the summary's metrics.team_execution)")
    brake_on_stray: bool = field(
        True, doc="a robot whose estimate enters an uncommanded cell brakes to rest where it is until the replan "
        "at the next period boundary (false: it keeps tracking the stale reference until then)")
    reinit_depth_fraction: float = field(
        0.25, unit="1",
        doc="a re-initialised x_m is placed this fraction of delta inside the eroded cell (never on its "
        "boundary, so the new P2 episode starts with a margin); 0: on the boundary when the estimate is outside")
    start_wait: int = field(
        5, unit="periods",
        doc="settle holds [periods] a move may wait for A1.start before it starts anyway (and A1.start "
        "records the violation)")
    handover_max_turn_deg: float = field(
        30.0, unit="deg",
        doc="thesis mode: a move that begins while x_m still moves (a moving hand-over) may turn at most "
        "this angle [deg] from x_m's velocity (A1.handover); a sharper turn waits in its cell while x_m brakes "
        "to rest and starts from rest (A1.start). 180: every moving hand-over goes on")
    pose_log_period: float | None = field(
        None, unit="s", doc="period [s] of the pose/estimate topics in the log; a multiple of the estimator period "
        "(None: the tracker period)"
    )
    status_period: float = field(2.0, unit="s", doc="wall seconds between status lines (0: quiet)")
    log_flush_period: float = field(1.0, unit="s", doc="wall seconds between log chunk flushes")
    foxglove: bool = field(
        True, doc="also log the run in Foxglove's well-known schemas (/foxglove/... topics: cells, plan, MPC "
        "horizon, poses, x_m, reference) for Foxglove's 3-D panel (hiercon_mj.runtime.foxglove)")
    tables: Literal["parquet", "csv", "none"] = field(
        "parquet", doc="per-run sample tables written into the run directory (hiercon_mj.runtime.tables)")

    def __post_init__(self) -> None:
        if self.driver not in driver_names():
            raise ValueError(f"`driver` must be one of {list(driver_names())}, got {self.driver!r}")
        if self.laps is not None and (not isinstance(self.laps, int) or self.laps < 0):
            raise ValueError(f"`laps` must be a non-negative integer or unset, got {self.laps!r}")
        for name in ("duration", "estimator_period", "completion_margin", "p1_epsilon", "pose_log_period"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a positive number or unset, got {v!r}")
        for name in ("max_time", "transition_timeout", "log_flush_period"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a positive number, got {v!r}")
        if self.status_period < 0:
            raise ValueError(f"`status_period` must be >= 0, got {self.status_period!r}")
        if self.goto_lookahead < 1:
            raise ValueError(f"`goto_lookahead` must be at least 1, got {self.goto_lookahead!r}")
        if self.max_replans < 0:
            raise ValueError(f"`max_replans` must be >= 0, got {self.max_replans!r}")
        if not (isinstance(self.reinit_depth_fraction, int | float) and 0 <= self.reinit_depth_fraction < 1):
            raise ValueError(f"`reinit_depth_fraction` must be in [0, 1), got {self.reinit_depth_fraction!r}")
        t = self.handover_max_turn_deg
        if isinstance(t, bool) or not (isinstance(t, int | float) and 0 <= t <= 180):
            raise ValueError(f"`handover_max_turn_deg` must be an angle in [0, 180] degrees, got {t!r}")
        if not isinstance(self.start_wait, int) or self.start_wait < 0:
            raise ValueError(f"`start_wait` must be a non-negative integer, got {self.start_wait!r}")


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
    """Read an experiment TOML file. A relative preset file (``sim.preset``, ``robots[].preset``) is taken
    from the file's folder.

    Raises:
        ConfigError: the file is missing, is not valid TOML (with line and column), or does not match
            the schema (the dotted key is named).
    """
    path = Path(path)
    data = read_toml(path, what="experiment file")
    _resolve_presets(data, path.parent)
    try:
        return experiment_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def _resolve_presets(data: dict[str, Any], folder: Path) -> None:
    """Relative preset files (``sim.preset``, ``robots[].preset`` ending in ``.toml``) become paths against
    the experiment file's ``folder`` (not the working directory), in place; names and absolute paths stay."""

    def fix(table: Any) -> None:
        if isinstance(table, dict):
            value = table.get("preset")
            if isinstance(value, str) and value.endswith(".toml") and not Path(value).is_absolute():
                table["preset"] = str(folder / value)

    fix(data.get("sim"))
    robots = data.get("robots")
    for r in robots if isinstance(robots, list) else ():
        fix(r)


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
