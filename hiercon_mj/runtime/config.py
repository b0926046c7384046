"""Config section ``[run]``: how long, on which driver, and with what seed."""

from __future__ import annotations

import dataclasses
from typing import Literal

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Run-time options of the hierarchy loop."""

    driver: Literal["ideal", "mujoco", "lab"] = field("mujoco", doc="which driver runs the robots")
    laps: int | None = field(1, doc="stop after this many completed suffix cycles")
    duration: float | None = field(None, doc="stop after this much driver time [s]")
    seed: int = field(0, doc="seed of every random process")
    estimator: Literal["passthrough", "ekf"] = field("passthrough", doc="state estimator")
