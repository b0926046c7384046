"""P1.hw, the go-to-point controller's promise: the lag bound against a closed-form chase."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiercon_mj.contracts.goto import check_goto, lag_bound


def _chase(steps: int, step: float, T: float, k_v: float, k_a: int, dt: float = 1e-3):
    """A point obeying ḋ = -k_v d exactly (the unsaturated go-to-point law facing its target) towards the
    target x_m((k + k_a)T) during period k, with x_m advancing ``step`` per period along x."""
    mid_t = np.arange(steps + 1) * T
    mid_xy = np.column_stack([mid_t / T * step, np.zeros(steps + 1)])
    t, xy, p = [], [], 0.0
    n = round(T / dt)
    for k in range(steps):
        g = (k + k_a) * step
        for i in range(n):
            tk = k * T + i * dt
            t.append(tk)
            xy.append((g - (g - p) * math.exp(-k_v * i * dt), 0.0))
        p = g - (g - p) * math.exp(-k_v * T)
    t.append(steps * T)
    xy.append((p, 0.0))
    return np.array(t), np.array(xy), mid_t, mid_xy


def test_the_bound_is_the_fixed_point_of_the_chase_plus_delta() -> None:
    T, k_v, step, delta = 0.5, 2.0, 0.08, 0.01
    # closed form: the steady-state lag behind the previous target is step / (e^{k_v T} - 1)
    fixed = step / (math.exp(k_v * T) - 1.0)
    assert lag_bound(step, period=T, lookahead=1, k_v=k_v, delta=delta) == pytest.approx(fixed + delta)
    assert lag_bound(step, period=T, lookahead=3, k_v=k_v, delta=delta) == pytest.approx(2 * step + fixed + delta)
    t, xy, mt, mxy = _chase(40, step, T, k_v, 1)
    v = check_goto(t, xy, mt, mxy, period=T, lookahead=1, k_v=k_v, delta=delta)
    assert v.holds and v.samples == len(mt)
    # the chase converges to the fixed point from below: its worst boundary error approaches it
    assert v.extra["max_boundary_error"] == pytest.approx(fixed, rel=1e-3)
    assert v.margin == pytest.approx(delta, rel=0.05)


def test_lookahead_two_leads_x_m() -> None:
    T, k_v, step, delta = 0.5, 2.0, 0.05, 0.01
    t, xy, mt, mxy = _chase(40, step, T, k_v, 2)
    v = check_goto(t, xy, mt, mxy, period=T, lookahead=2, k_v=k_v, delta=delta)
    # at steady state the robot is step/(e^{k_v T} - 1) behind the previous target, which is one step ahead
    expected = step - step / (math.exp(k_v * T) - 1.0)
    assert v.holds and v.extra["max_boundary_error"] == pytest.approx(expected, rel=2e-3)


def test_a_robot_that_stops_violates_it_at_the_right_boundary() -> None:
    T, k_v, step, delta = 0.5, 2.0, 0.05, 0.01
    t, xy, mt, mxy = _chase(30, step, T, k_v, 1)
    stop = np.searchsorted(t, 6.0)
    xy[stop:] = xy[stop]  # the robot stops at t = 6 s while x_m goes on
    v = check_goto(t, xy, mt, mxy, period=T, lookahead=1, k_v=k_v, delta=delta)
    eps = v.extra["epsilon_hw"]
    errs = np.abs(xy[np.searchsorted(t, mt).clip(0, len(t) - 1), 0] - mxy[:, 0])
    first = float(mt[np.flatnonzero(errs > eps)[0]])
    assert not v.holds and v.first_violation_s == pytest.approx(first)
    assert v.margin == pytest.approx(eps - errs.max())


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="lookahead"):
        lag_bound(0.1, period=0.5, lookahead=0, k_v=2.0, delta=0.01)
    with pytest.raises(ValueError, match="period"):
        lag_bound(0.1, period=0.0, lookahead=1, k_v=2.0, delta=0.01)
