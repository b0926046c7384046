"""The hardware fallback (thesis ch. 8): a go-to-point proportional controller, rotate first.

The destination is ``reference.p`` (the middle layer's predicted position). With ``d = |p_goal - p|`` and
``φ = wrap(atan2(p_goal - p) - θ)`` (heading error, rad)::

    d <= tolerance              →  v = 0, ω = 0                       (reached)
    |φ| > rotate_threshold      →  v = 0, ω = sat(k_ω φ, ω_max)        (turn in place first)
    otherwise                   →  v = min(k_v d cos φ, v_max), ω = sat(k_ω φ, ω_max)

``cos φ > 0`` whenever the robot drives (thresholds up to π/2), and v is never negative. From any heading
the robot first turns until ``|φ| ≤ rotate_threshold`` (|φ| shrinks at rate k_ω|φ| or ω_max), then
drives with ``ḋ = -v cos φ < 0`` while φ keeps shrinking, so it reaches the tolerance ball.
"""

from __future__ import annotations

import math

from hiercon_mj.tracking.config import TrackingConfig
from hiercon_mj.tracking.interpolator import Reference
from hiercon_mj.tracking.unicycle import UnicycleCommand, UnicycleState

_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    """Angle [rad] wrapped into (-π, π]."""
    return math.pi - (math.pi - a) % _TWO_PI


class GoToPointController:
    """Proportional go-to-point controller with a rotate-in-place rule (see the module docstring).

    Attributes:
        steps: :meth:`step` calls since :meth:`reset`.
        rotate_steps: steps on which the rotate-in-place rule acted.
        reached_steps: steps on which the goal was within the tolerance.
    """

    def __init__(self, config: TrackingConfig | None = None) -> None:
        cfg = config or TrackingConfig()
        self.config = cfg
        self._kv, self._kw = cfg.goto_k_v, cfg.goto_k_omega
        self._thr, self._tol = cfg.goto_rotate_threshold, cfg.goto_tolerance
        self._vmax, self._wmax = cfg.goto_v_max, cfg.goto_omega_max
        self.steps = self.rotate_steps = self.reached_steps = 0

    def reset(self, state: UnicycleState) -> None:
        """Clear the counters (the controller is memoryless otherwise)."""
        self.steps = self.rotate_steps = self.reached_steps = 0

    def step(self, state: UnicycleState, reference: Reference, t: float) -> UnicycleCommand:
        """(v [m/s], ω [rad/s]) towards ``reference.p`` from ``state`` (its v, ω are not used)."""
        self.steps += 1
        gx, gy = reference.p
        ex = gx - state.x
        ey = gy - state.y
        d = math.hypot(ex, ey)
        if d <= self._tol:
            self.reached_steps += 1
            return UnicycleCommand(0.0, 0.0)
        phi = _wrap(math.atan2(ey, ex) - state.theta)
        w = self._kw * phi
        wmax = self._wmax
        w = wmax if w > wmax else (-wmax if w < -wmax else w)
        if abs(phi) > self._thr:
            self.rotate_steps += 1
            return UnicycleCommand(0.0, w)
        v = self._kv * d * math.cos(phi)
        v = min(max(v, 0.0), self._vmax)
        return UnicycleCommand(v, w)
