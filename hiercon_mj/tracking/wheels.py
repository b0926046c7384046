"""Differential-drive wheel maps: ``(v, ω) ↔ (v_left, v_right)`` (thesis ch. 8), curvature-keeping saturation.

``v_r = v + ω L/2``, ``v_l = v - ω L/2`` with L the distance between the wheels [m]. Saturation scales both
wheels by one factor, so the curvature ``ω/v`` (the path) is kept and only the speed along it drops.
"""

from __future__ import annotations

import math
import numbers

from hiercon_mj.wheels import WheelSpeeds


def _check_positive(name: str, value: float) -> None:
    if type(value) is float and 0.0 < value < math.inf:  # the hot path (every tracker tick): no ABC check
        return
    if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"`{name}` must be a positive finite number, got {value!r}")


def wheels_from_unicycle(v: float, omega: float, *, wheel_base: float, speed_max: float) -> WheelSpeeds:
    """Wheel rim speeds [m/s] for forward speed ``v`` [m/s] and turn rate ``omega`` [rad/s].

    If a wheel would exceed ``speed_max`` [m/s] in magnitude, both are scaled by
    ``speed_max / max(|v_l|, |v_r|)``: the result has the same curvature and turns in the same sense.

    Raises:
        ValueError: non-finite ``v``/``omega``, or non-positive ``wheel_base``/``speed_max``.
    """
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f"`v` and `omega` must be finite, got v={v!r}, omega={omega!r}")
    _check_positive("wheel_base", wheel_base)
    _check_positive("speed_max", speed_max)
    half = 0.5 * omega * wheel_base
    left, right = v - half, v + half
    peak = max(abs(left), abs(right))
    if peak > speed_max:
        k = speed_max / peak
        left, right = left * k, right * k
    return WheelSpeeds(left=float(left), right=float(right))


def unicycle_from_wheels(ws: WheelSpeeds, *, wheel_base: float) -> tuple[float, float]:
    """``(v [m/s], ω [rad/s])`` of wheel rim speeds ``ws`` [m/s] (the exact inverse of the unsaturated map).

    Raises:
        ValueError: non-positive ``wheel_base`` or non-finite wheel speeds.
    """
    return unicycle_from_rims(ws.left, ws.right, wheel_base=wheel_base)


def unicycle_from_rims(left: float, right: float, *, wheel_base: float) -> tuple[float, float]:
    """:func:`unicycle_from_wheels` of two rim speeds [m/s] given as numbers (the loop's per-tick path: no
    :class:`WheelSpeeds` built for it); that function calls this one.

    Raises:
        ValueError: non-positive ``wheel_base`` or non-finite wheel speeds.
    """
    _check_positive("wheel_base", wheel_base)
    if not (math.isfinite(left) and math.isfinite(right)):
        raise ValueError(f"wheel speeds must be finite, got left={left!r}, right={right!r}")
    return 0.5 * (left + right), (right - left) / wheel_base
