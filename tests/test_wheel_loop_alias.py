"""The PC-side wheel loop's mocap speeds (hiercon_mj/drivers/compensation.py, ``WheelLoop.update``) on fast
spins: closed-form poses of a unicycle at constant (v, ω), delivered as a NatNet rigid body delivers them
(float32 position and heading, heading wrapped to (−π, π]), against the closed form of what the loop must
measure.

Closed forms (independent of the loop's code): a unicycle at forward speed v [m/s] and turn rate ω [rad/s]
from (0, 0, 0) is at x = (v/ω) sin ωt, y = (v/ω)(1 − cos ωt), θ = ωt. One sample step of Δ [s] is a chord
of length 2 (v/ω) sin(ωΔ/2) along the step's mid heading, so the per-sample forward travel over the
window is v · sin(ωΔ/2) / (ωΔ/2) per second; the heading unwrapped per sample is ωt exactly while
|ω|Δ < π. The wheel speeds are y_l = v − ωL/2, y_r = v + ωL/2 (the module docstring's formula).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiercon_mj.drivers.compensation import LoopGains, WheelLoop
from hiercon_mj.wheels import WheelSpeeds

L = 0.041  # wheel base [m]
DT = 0.01  # estimator (mocap) period [s]
EPS32 = float(np.finfo(np.float32).eps)


def _measure(v: float, om: float, *, seconds: float = 1.0, drop: int = 0) -> tuple[float, float]:
    """Feed ``seconds`` of closed-form poses to a fresh loop; its last measured wheel speeds (y_l, y_r)."""
    lp = WheelLoop(LoopGains(), wheel_base=L, delay=0.0)
    n = int(round(seconds / DT))
    for k in range(n + 1):
        t = k * DT
        lp.reference(t, WheelSpeeds(v - 0.5 * om * L, v + 0.5 * om * L))
        if drop and k % drop == drop - 1:
            lp.update(t, None, DT)  # a dropout: the next step spans 2 Δ
            continue
        if abs(om) > 0:
            x, y = (v / om) * math.sin(om * t), (v / om) * (1.0 - math.cos(om * t))
        else:
            x, y = v * t, 0.0
        th = math.remainder(om * t, 2.0 * math.pi)  # what the pose source reports
        pose = np.array([x, y, th], dtype=np.float32).astype(float)  # NatNet float32
        lp.update(t, pose, DT)
    assert lp.measured is not None
    return lp.measured


def _bound(v: float, om: float) -> float:
    """Float32 rounding of the poses, carried through the window: each end's heading is off by at most
    eps32·π/2 and each position by eps32·|p|/2; the window (0.5 s, every step's error telescopes but for
    the two ends and the mid-heading projections) divides by W, the wheel speed multiplies the heading
    error by L/2. A generous 20× covers the projections' second-order terms."""
    W = LoopGains().window
    p = abs(v / om) if om else abs(v)
    return 20.0 * EPS32 * (math.pi * 0.5 * L + 2.0 * p + 1e-3) / W


@pytest.mark.parametrize("om", [7.0, -7.0, 12.5, 28.0, -28.0, 100.0, 300.0])
def test_a_fast_spin_in_place_is_measured_at_its_true_rate(om: float) -> None:
    """Above 2π rad/s one remainder over the 0.5 s window aliases (sign flip at 7 rad/s); per-sample
    unwrapping is exact up to π / Δ = 314 rad/s."""
    yl, yr = _measure(0.0, om)
    assert yl == pytest.approx(-0.5 * om * L, abs=_bound(0.0, om))
    assert yr == pytest.approx(0.5 * om * L, abs=_bound(0.0, om))


@pytest.mark.parametrize(("v", "om"), [(0.3, 9.0), (-0.2, 20.0), (0.25, -28.0)])
def test_a_fast_arc_gives_the_closed_form_chord_speed_and_turn_rate(v: float, om: float) -> None:
    yl, yr = _measure(v, om)
    x = 0.5 * om * DT
    v_meas = v * math.sin(x) / x  # per-step chord / Δ (module docstring of this test)
    assert 0.5 * (yl + yr) == pytest.approx(v_meas, abs=_bound(v, om))
    assert (yr - yl) / L == pytest.approx(om, abs=_bound(v, om) / L * 2)


def test_dropouts_keep_the_unwrapping_exact_below_pi_over_the_gap() -> None:
    """Every third sample missing: a step spans 2 Δ; 28 rad/s × 0.02 s = 0.56 rad < π, still exact."""
    yl, yr = _measure(0.0, 28.0, drop=3)
    assert yr - yl == pytest.approx(28.0 * L, abs=2 * _bound(0.0, 28.0))


def test_above_pi_over_the_sample_period_the_rate_aliases_as_stated() -> None:
    """The stated bound is the real one: at |ω| Δ > π each step wraps, and the loop measures ω − 2π/Δ."""
    om = 400.0  # 4 rad per step
    yl, yr = _measure(0.0, om)
    alias = om - 2.0 * math.pi / DT
    assert (yr - yl) / L == pytest.approx(alias, abs=1e-3)
