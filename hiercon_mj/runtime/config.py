"""Config section ``[run]``: how long, on which driver, with what seed, and how the hierarchy is glued."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Run-time options of the hierarchy loop (see :mod:`hiercon_mj.runtime.hierarchy`)."""

    driver: Literal["ideal", "mujoco", "lab"] = field("mujoco", doc="which driver runs the robots")
    laps: int | None = field(1, doc="stop after this many completed suffix cycles (None: no lap limit)")
    duration: float | None = field(
        None, doc="stop after this much driver time [s], at the first middle-layer period at or after it "
        "(None: no time limit)")
    seed: int = field(0, doc="seed of every random process")
    estimator: Literal["passthrough", "ekf"] = field(
        "passthrough", doc="state estimator between observation and control ('ekf': the noise model of "
        "[lab] ekf when the experiment has a [lab] section, else the EKF's defaults)")
    estimator_period: float | None = field(
        None, doc="estimator period [s]; a multiple of the driver's observation period (None: equal to it)"
    )
    mid_state: Literal["model", "measured"] = field(
        "model",
        doc="mid-level state the MPC starts from each period: 'model' = the double integrator's own state "
        "(the abstraction; P1 keeps the plant within delta of it), 'measured' = the estimated position with "
        "the model's velocity (thesis ch. 8 hardware style; P1 then only measures the deviation between "
        "samples, since the mid-level signal is the sampled plant)",
    )
    completion_margin: float | None = field(
        None, doc="a transition is complete when the plant is this deep [m] (L-inf) in the target cell "
        "(None: delta) and the mid-level state is in C_pj",
    )
    goto_lookahead: int = field(
        1, doc="hardware mode: the destination is the MPC's predicted position this many periods ahead"
    )
    p1_epsilon: float | None = field(None, doc="P1's epsilon at the samples t = kT [m] (None: delta)")
    exclusive_cells: bool = field(
        True, doc="teams: a robot holds in its cell while its next cell is still occupied by another robot"
    )
    max_time: float = field(1800.0, doc="driver time [s] after which a run that has not finished times out")
    transition_timeout: float = field(
        120.0, doc="driver time [s] one plan step may take before the run ends as stalled"
    )
    max_replans: int = field(20, doc="replans allowed before the run ends as unrecoverable")
    pose_log_period: float | None = field(
        None, doc="period [s] of the pose/estimate topics in the log; a multiple of the estimator period "
        "(None: the tracker period)"
    )
    status_period: float = field(2.0, doc="wall seconds between status lines (0: quiet)")
    log_flush_period: float = field(1.0, doc="wall seconds between log chunk flushes")
    foxglove: bool = field(
        True, doc="also log the run in Foxglove's well-known schemas (/foxglove/... topics: cells, plan, MPC "
        "horizon, poses, x_m, reference) for Foxglove's 3-D panel (hiercon_mj.runtime.foxglove)")
    tables: Literal["parquet", "csv", "none"] = field(
        "parquet", doc="per-run sample tables written into the run directory (hiercon_mj.runtime.tables)")

    def __post_init__(self) -> None:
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
