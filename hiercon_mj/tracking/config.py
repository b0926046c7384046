"""Config section ``[tracking]`` of the bottom layer (thesis appendices B, C and ch. 8)."""

from __future__ import annotations

import dataclasses
from typing import Literal

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Bottom-layer mode, rate and gains."""

    mode: Literal["thesis", "hardware"] = field(
        "thesis", doc="'thesis': interpolator + feedback linearization; 'hardware': go-to-point P-controller"
    )
    period: float = field(0.05, doc="tracker period [s] (thesis: 20 Hz)")
    alpha: float = field(0.5, doc="interpolator blend window as a fraction of T (0 < alpha <= 1)")
    kp: float = field(17.0, doc="feedback linearization position gain [1/s^2]")
    kd: float = field(1.6, doc="feedback linearization velocity gain [1/s]")
    sigma: float = field(17.0, doc="backstepping gain on the heading-rate error [1/s]")
    v_min: float = field(0.01, doc="|v| floor for the 1/v singularity [m/s] (thesis starts at 0.01)")
    wheel_base: float = field(0.041, doc="wheel distance L for (v, omega) <-> wheels [m]")
    wheel_speed_max: float = field(0.6, doc="wheel speed limit [m/s]; saturation keeps the curvature")
    goto_k_v: float = field(2.0, doc="go-to-point linear gain [1/s]")
    goto_k_omega: float = field(6.0, doc="go-to-point heading gain [1/s]")
    goto_rotate_threshold: float = field(0.6, doc="turn in place above this heading error [rad]")
    goto_tolerance: float = field(0.005, doc="distance at which the goal counts as reached [m]")
