"""Config section ``[tracking]`` of the bottom layer (thesis appendices B, C and ch. 8)."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Bottom-layer mode, rate and gains.

    ``alpha`` defaults to the thesis's 1: the widest window gives the smallest reference accelerations
    (peak ``5|Δv|/(αT)``), and the deviation from the linear interpolator stays ``≤ 0.0272 α T |Δv|``
    (see :mod:`hiercon_mj.tracking.interpolator`), below the thesis's 3/32 bound for any α.
    """

    mode: Literal["thesis", "hardware"] = field(
        "thesis", doc="'thesis': interpolator + feedback linearization; 'hardware': go-to-point P-controller"
    )
    period: float = field(0.05, unit="s", doc="tracker period [s] (thesis: 20 Hz)")
    alpha: float = field(1.0, unit="1", doc="interpolator blend window as a fraction of T (0 < alpha <= 1; thesis: 1)")
    kp: float = field(17.0, unit="1/s^2", doc="feedback linearization position gain [1/s^2]")
    kd: float = field(
        4.0, unit="1/s",
        doc="feedback linearization velocity gain [1/s] (thesis 1.6: damping ratio kd / (2 sqrt(kp)) 0.19; "
        "4.0 gives 0.49 and keeps P1 on teams and MuJoCo, see README)"
    )
    sigma: float = field(17.0, unit="1/s", doc="backstepping gain on the heading-rate error [1/s]")
    v_min: float = field(
        0.01, unit="m/s",
        doc="|v| floor for the 1/v singularity [m/s] (thesis starts at 0.01); v -> sign(v) v_min below it"
    )
    low_speed: Literal["smooth", "floor"] = field(
        "smooth", doc="1/v in the law near v = 0: 'smooth' = the C1 inverse v^3 / (v^4 + v_min^4) and a start from "
        "rest at v = 0; 'floor' = the thesis's sign(v) max(|v|, v_min) and start at +-v_min, whose zero crossings "
        "flip the heading target (see hiercon_mj.tracking.feedback)"
    )
    velocity_source: Literal["internal", "measured"] = field(
        "internal",
        doc="(v, omega) the law uses: 'internal' = the tracker's own integrators of (a, alpha) (dynamic "
        "extension; state.v/omega only seed them at reset); 'measured' = state.v/state.omega every step",
    )
    wheel_base: float = field(0.041, unit="m", doc="wheel distance L for (v, omega) <-> wheels [m]")
    wheel_speed_max: float = field(0.6, unit="m/s", doc="wheel speed limit [m/s]; saturation keeps the curvature")
    goto_k_v: float = field(2.0, unit="1/s",
                            doc="go-to-point linear gain: v = k_v * distance * cos(heading error) [1/s]")
    goto_k_omega: float = field(6.0, unit="1/s", doc="go-to-point heading gain: omega = k_omega * heading error [1/s]")
    goto_rotate_threshold: float = field(0.6, unit="rad", doc="turn in place (v = 0) above this heading error [rad]")
    goto_tolerance: float = field(0.005, unit="m",
                                  doc="distance at which the goal counts as reached (v = omega = 0) [m]")
    goto_v_max: float = field(0.3, unit="m/s", doc="go-to-point forward speed cap [m/s]")
    goto_omega_max: float = field(10.0, unit="rad/s", doc="go-to-point turn rate cap [rad/s]")
    align: bool = field(
        True, doc="thesis mode: turn in place (x_m held at rest, the period counted against N) before a move "
        "from rest whose direction is more than align_threshold off the heading (hiercon_mj.tracking.align)"
    )
    align_threshold: float = field(0.35, unit="rad", doc="heading error above which a move from rest turns first [rad]")
    align_k_omega: float = field(6.0, unit="1/s", doc="turn-in-place gain: omega = k * heading error [1/s]")
    align_omega_max: float = field(6.0, unit="rad/s", doc="turn-in-place rate cap [rad/s]")
    align_min_travel: float = field(
        0.01, unit="m", doc="the predicted motion's direction is taken at its first point this far from x_m [m]"
    )
    align_start: bool = field(
        True, doc="thesis mode: when a move from rest begins one period later (x_m's first predicted step is "
        "flat, as after every held period), keep turning to the motion direction and start the feedback law "
        "u* alpha T / 2 before x_m moves, where the reference is at rest, instead of running it at its v_min "
        "floor through the flat period (hiercon_mj.runtime.stack)"
    )
    park: bool = field(
        True, doc="thesis mode: while x_m rests and the plant is within 2.5 mm of it, hold still instead of "
        "running the feedback law at its v -> 0 floor"
    )
    reverse: bool = field(True, doc="thesis mode: drive a move from rest backwards when that needs less turning")

    def __post_init__(self) -> None:
        positive = ("period", "kp", "kd", "sigma", "v_min", "wheel_base", "wheel_speed_max", "goto_k_v",
                    "goto_k_omega", "goto_v_max", "goto_omega_max", "align_k_omega", "align_omega_max",
                    "align_min_travel")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a positive number, got {value!r}")
        if not (0.0 < self.alpha <= 1.0):
            raise ValueError(f"`alpha` must be in (0, 1], got {self.alpha!r}")
        if not (0.0 < self.goto_rotate_threshold <= math.pi):
            raise ValueError(f"`goto_rotate_threshold` must be in (0, pi] rad, got {self.goto_rotate_threshold!r}")
        if not (0.0 < self.align_threshold <= math.pi):
            raise ValueError(f"`align_threshold` must be in (0, pi] rad, got {self.align_threshold!r}")
        if not (math.isfinite(self.goto_tolerance) and self.goto_tolerance >= 0.0):
            raise ValueError(f"`goto_tolerance` must be a non-negative distance, got {self.goto_tolerance!r}")
        if self.mode not in ("thesis", "hardware"):
            raise ValueError(f"`mode` must be 'thesis' or 'hardware', got {self.mode!r}")
        if self.low_speed not in ("smooth", "floor"):
            raise ValueError(f"`low_speed` must be 'smooth' or 'floor', got {self.low_speed!r}")
        if self.velocity_source not in ("internal", "measured"):
            raise ValueError(f"`velocity_source` must be 'internal' or 'measured', got {self.velocity_source!r}")
