"""The interpolator T_α,T: through the points, C³, the c·α·T·|Δv| bound (tight), streaming continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiercon_mj.tracking.interpolator import (
    ACCEL_CONSTANT,
    DEVIATION_CONSTANT,
    JERK_CONSTANT,
    PEAK_FRACTION,
    THESIS_DEVIATION_CONSTANT,
    StreamingInterpolator,
    deviation_bound,
    interpolate,
)


def double_integrator(rng: np.random.Generator, *, n: int, period: float, dv_max: float,
                      p0=(0.2, 0.6), v0=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Points and velocities of p[k+1] = p[k] + T v[k], v[k+1] = v[k] + u[k], |u| <= dv_max."""
    p, v = np.array(p0, float), np.array(v0, float)
    pts, vel = [p.copy()], [v.copy()]
    for _ in range(n):
        p = p + period * v
        v = v + rng.uniform(-dv_max, dv_max, size=2)
        pts.append(p.copy())
        vel.append(v.copy())
    return np.array(pts), np.array(vel)


def state(interp: StreamingInterpolator, t: float) -> np.ndarray:
    r = interp.evaluate(t)
    return np.array([r.p, r.dp, r.ddp, r.dddp])


def linear_oracle(t0: float, period: float, pts: np.ndarray, vel: np.ndarray, t: float) -> np.ndarray:
    """Independent linear interpolator through the points (extended by the last velocity)."""
    tk = t0 + period * np.arange(len(pts))
    if t >= tk[-1]:
        return pts[-1] + vel[-1] * (t - tk[-1])
    return np.array([np.interp(t, tk, pts[:, 0]), np.interp(t, tk, pts[:, 1])])


def test_constant_matches_its_closed_form_and_the_thesis_comparison():
    u = PEAK_FRACTION
    h = u * (1 - u) ** 4 * (3 * u + 2) / 2
    assert pytest.approx(h / 4, rel=1e-14) == DEVIATION_CONSTANT
    # u* is where h' = (u-1)^3 (9u^2 + 2u - 1) vanishes inside (0, 1)
    assert 9 * u * u + 2 * u - 1 == pytest.approx(0.0, abs=1e-15)
    grid = np.linspace(0.0, 1.0, 200001)
    hs = grid * (1 - grid) ** 4 * (3 * grid + 2) / 2
    assert hs.min() >= 0.0 and hs.max() / 4 == pytest.approx(DEVIATION_CONSTANT, rel=1e-9)
    # the thesis's 3/32: a cubic smoothstep velocity blend, integrated over half its window (centre)
    s = np.linspace(0.0, 0.5, 100001)
    smooth = 3 * s**2 - 2 * s**3
    assert np.trapezoid(smooth, s) == pytest.approx(THESIS_DEVIATION_CONSTANT, rel=1e-8)
    assert deviation_bound(0.5, 2.0, -0.1) == pytest.approx(DEVIATION_CONSTANT * 0.5 * 2.0 * 0.1)


@pytest.mark.parametrize("alpha", [0.3, 1.0])
def test_passes_through_every_point_and_equals_linear_outside_windows(alpha):
    rng = np.random.default_rng(1)
    T = 0.5
    pts, vel = double_integrator(rng, n=12, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    interp.push(3.0, pts, vel)
    for k, p in enumerate(pts):
        r = interp.evaluate(3.0 + k * T)
        assert r.p == pytest.approx(tuple(p), abs=1e-14)
    w = alpha * T / 2
    for t in np.linspace(3.0, 3.0 + 12 * T, 997):
        tau = (t - 3.0) / T
        dist = abs(tau - round(tau)) * T
        if dist > w + 1e-12:
            r = interp.evaluate(float(t))
            k = math.floor(tau)
            slope = (pts[k + 1] - pts[k]) / T
            np.testing.assert_allclose(r.p, linear_oracle(3.0, T, pts, vel, t), atol=1e-14)
            np.testing.assert_allclose(r.dp, slope, atol=1e-14)
            assert r.ddp == (0.0, 0.0) and r.dddp == (0.0, 0.0)


def test_derivatives_are_the_derivatives():
    """Analytic ṗ, p̈, p⃛ against central differences of the level below, at random instants."""
    rng = np.random.default_rng(2)
    T, alpha = 1.0, 0.8
    pts, vel = double_integrator(rng, n=8, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, vel)
    eps = 1e-6
    for t in rng.uniform(0.0, 8.0, size=300):
        lo, hi = state(interp, t - eps), state(interp, t + eps)
        mid = state(interp, t)
        fd = (hi - lo) / (2 * eps)
        # each level's derivative is the next level; the fourth derivative is bounded (≈ 120 |Δv|/w³)
        np.testing.assert_allclose(fd[0], mid[1], atol=1e-8)
        np.testing.assert_allclose(fd[1], mid[2], atol=1e-7)
        np.testing.assert_allclose(fd[2], mid[3], atol=2e-5)


def test_c3_continuity_at_knots_and_window_edges():
    rng = np.random.default_rng(3)
    T, alpha = 1.0, 0.6
    pts, vel = double_integrator(rng, n=6, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, vel)
    w = alpha * T / 2
    eps = 1e-9
    # fourth derivative ≤ 120 |Δv| /(2 w³) ≈ 140 m/s⁴ here, so a jump-free level differs by ≤ ~1e-6 · eps⁰
    for k in range(1, 6):
        for t in (k * T, k * T - w, k * T + w):
            jump = np.abs(state(interp, t + eps) - state(interp, t - eps))
            assert jump.max() < 1e-6, (t, jump)
    # the first derivative at a knot is the mean of the two slopes
    r = interp.evaluate(2 * T)
    s_in, s_out = (pts[2] - pts[1]) / T, (pts[3] - pts[2]) / T
    np.testing.assert_allclose(r.dp, (s_in + s_out) / 2, atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(
    alpha=st.floats(0.05, 1.0),
    period=st.floats(0.1, 2.0),
    dv=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)),
    v0=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
)
@pytest.mark.slow
def test_deviation_bound_holds_and_is_attained(alpha, period, dv, v0):
    """|x - x̄| ≤ c α T |Δv| componentwise, with equality at |t - t_k| = u* w (the bound is tight)."""
    v0 = np.array(v0)
    v1 = v0 + np.array(dv)
    pts = np.array([[0.0, 0.0], period * v0, period * v0 + period * v1])
    vel = np.array([v0, v1, v1])
    interp = StreamingInterpolator(period, alpha)
    interp.push(0.0, pts, vel)
    bound = DEVIATION_CONSTANT * alpha * period * np.abs(dv)
    w = alpha * period / 2
    # The interpolator sees Δv through the points, (p_{k+1} - p_k)/T, i.e. with a rounding error of a few
    # ulps of the speed: allow that much (1e-11 |v|, far below any Δv the bound is about).
    dv_round = 1e-11 * float(np.max(np.abs(np.r_[v0, v1])))
    tol_dev = DEVIATION_CONSTANT * alpha * period * dv_round + 1e-15
    worst = np.zeros(2)
    for t in np.linspace(period - w, period + w, 401):
        dev = np.abs(np.array(interp.evaluate(float(t)).p) - linear_oracle(0.0, period, pts, vel, float(t)))
        assert np.all(dev <= bound * (1 + 1e-9) + tol_dev)
        worst = np.maximum(worst, dev)
    for t in (period - PEAK_FRACTION * w, period + PEAK_FRACTION * w):
        dev = np.abs(np.array(interp.evaluate(t).p) - linear_oracle(0.0, period, pts, vel, t))
        np.testing.assert_allclose(dev, bound, rtol=1e-9, atol=tol_dev)
    # the docstring's higher-derivative peaks, attained: |ẍ| at the knot, the jerk's near u_j w
    acc = ACCEL_CONSTANT * np.abs(dv) / (alpha * period)
    jerk = JERK_CONSTANT * np.abs(dv) / (alpha * period) ** 2
    tol_acc = ACCEL_CONSTANT * dv_round / (alpha * period) + 1e-15
    tol_jerk = JERK_CONSTANT * dv_round / (alpha * period) ** 2 + 1e-15
    peak_acc, peak_jerk = np.zeros(2), np.zeros(2)
    for t in np.linspace(period - w, period + w, 2001):
        r = interp.evaluate(float(t))
        peak_acc = np.maximum(peak_acc, np.abs(r.ddp))
        peak_jerk = np.maximum(peak_jerk, np.abs(r.dddp))
    assert np.all(peak_acc <= acc * (1 + 1e-9) + tol_acc)
    assert np.all(peak_jerk <= jerk * (1 + 1e-9) + tol_jerk)
    np.testing.assert_allclose(np.abs(interp.evaluate(period).ddp), acc, rtol=1e-9, atol=tol_acc)
    np.testing.assert_allclose(peak_jerk, jerk, rtol=1e-4, atol=tol_jerk)


@pytest.mark.parametrize("dv", [(0.08, -0.03), (-0.05, 0.12)])
def test_velocity_bounds_of_the_docstring(dv):
    """|ẋ - ẋ̄| <= |Δv|/2 (attained at the knot, where ẋ is the mean slope) and the velocity leaves the
    interval [s_{k-1}, s_k] by at most 0.1437 |Δv| (= max(-h')/2 = 0.28731/2, attained)."""
    T, alpha = 1.0, 0.7
    v0, dv = np.array([0.1, -0.05]), np.array(dv)
    v1 = v0 + dv
    pts = np.array([[0.0, 0.0], T * v0, T * v0 + T * v1])
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, np.array([v0, v1, v1]))
    w = alpha * T / 2
    ts = np.linspace(T - w, T + w, 20001)
    dp = np.array([interp.evaluate(float(t)).dp for t in ts])
    lin = np.where((ts < T)[:, None], v0, v1)  # ẋ̄: the slope of the segment
    np.testing.assert_allclose(np.abs(dp - lin).max(axis=0), np.abs(dv) / 2, rtol=1e-9)
    lo, hi = np.minimum(v0, v1), np.maximum(v0, v1)
    over = np.maximum(dp - hi, lo - dp).max(axis=0)
    u = np.linspace(0.0, 1.0, 200001)
    c_over = -((u - 1) ** 3 * (9 * u**2 + 2 * u - 1)).min() / 2
    assert c_over == pytest.approx(0.1437, abs=5e-5)
    np.testing.assert_allclose(over, c_over * np.abs(dv), rtol=1e-4)


def test_worst_ratio_on_random_mpc_like_trajectories():
    """Over many knots, max |x - x̄| / (c α T |Δv_k|) is 1 (attained, never exceeded)."""
    rng = np.random.default_rng(4)
    T, alpha = 1.0, 1.0
    pts, vel = double_integrator(rng, n=15, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, vel)
    slopes = np.diff(pts, axis=0) / T
    ratios = []
    for k in range(1, 15):
        dv = np.abs(slopes[k] - slopes[k - 1])
        for t in np.linspace(k - 0.5, k + 0.5, 2001):
            dev = np.abs(np.array(interp.evaluate(float(t)).p) - linear_oracle(0.0, T, pts, vel, float(t)))
            ratios.append(np.max(dev / (DEVIATION_CONSTANT * alpha * T * dv)))
    assert max(ratios) <= 1 + 1e-9
    assert max(ratios) > 0.999


def test_streaming_consistent_pushes_equal_one_batch():
    """Receding-horizon pushes that agree with each other give the batch curve of the executed points."""
    rng = np.random.default_rng(5)
    T, alpha = 1.0, 1.0
    pts, vel = double_integrator(rng, n=20, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    times = np.arange(0.0, 14.0, 0.05)
    got = []
    j = 0
    for t in times:
        while j * T <= t + 1e-12 and j <= 5 + int(t):
            interp.push(j * T, pts[j:j + 6], vel[j:j + 6])  # horizon 5, shifted each period
            assert interp.handover_gap < 1e-12
            j += 1
        got.append(state(interp, float(t)))
    batch = interpolate(T, alpha, 0.0, pts, vel, times)
    np.testing.assert_allclose(np.array(got), batch, atol=1e-12)


@pytest.mark.parametrize("late", [0.0, 0.03])
def test_streaming_inconsistent_push_is_c3_at_the_switch(late):
    rng = np.random.default_rng(6)
    T, alpha = 1.0, 1.0
    pts, vel = double_integrator(rng, n=10, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, vel)
    t0 = 3.0
    t_last = t0 - 0.05 + late + 0.05  # the tracker's latest evaluation (after t0 when the push is late)
    before = state(interp, t_last)
    # a replanned prediction that starts 2 cm off and turns differently
    other, ovel = double_integrator(rng, n=8, period=T, dv_max=0.05, p0=pts[3] + 0.02, v0=vel[3] + 0.03)
    interp.push(t0, other, ovel)
    assert interp.handover_gap > 0.01
    eps = 1e-9
    after = state(interp, t_last + eps)
    assert np.abs(after - before).max() < 1e-6
    # after the handover (t_h + τ_h, here past the window of knot t0) it is the new prediction's own curve
    t_end = t_last + interp.handover + 0.1
    fresh = StreamingInterpolator(T, alpha)
    fresh.push(t0, other, ovel)
    for t in (t_end, t_end + 2.0, t0 + 8 * T + 0.3):
        np.testing.assert_allclose(state(interp, t), state(fresh, t), atol=1e-14)
    # handover derivatives are the derivatives (finite differences inside the blend)
    t = t_last + 0.2
    fd = (state(interp, t + 1e-6) - state(interp, t - 1e-6)) / 2e-6
    np.testing.assert_allclose(fd[:3], state(interp, t)[1:], atol=1e-5)


def test_velocity_mismatch_is_reported():
    interp = StreamingInterpolator(1.0, 1.0)
    interp.push(0.0, [[0, 0], [1, 0], [2, 0]], [[1, 0], [1.5, 0], [1, 0]])
    assert interp.velocity_mismatch == pytest.approx(0.5)


def test_numpy_scalars_are_numbers():
    """Times and parameters may be NumPy scalars (what array arithmetic hands the caller)."""
    interp = StreamingInterpolator(np.float64(1.0), np.float32(0.5))
    interp.push(np.int64(2), [[0.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]])
    assert interp.evaluate(np.int64(3)).p == pytest.approx((1.0, 0.0))
    with pytest.raises(ValueError, match="`alpha` must be in"):
        StreamingInterpolator(1.0, "0.5")


def test_bad_input_is_rejected_with_names():
    with pytest.raises(ValueError, match="`alpha`"):
        StreamingInterpolator(1.0, 1.5)
    with pytest.raises(ValueError, match="`period`"):
        StreamingInterpolator(0.0, 0.5)
    interp = StreamingInterpolator(1.0, 0.5)
    with pytest.raises(RuntimeError, match="before any push"):
        interp.evaluate(0.0)
    with pytest.raises(ValueError, match=r"`points` must have shape \(K, 2\)"):
        interp.push(0.0, [1.0, 2.0], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="same shape"):
        interp.push(0.0, [[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="finite"):
        interp.push(0.0, [[math.nan, 0.0]], [[0.0, 0.0]])
    interp.push(1.0, [[0.0, 0.0]], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="`t` must be a finite"):
        interp.evaluate(math.nan)
    with pytest.raises(ValueError, match="earlier than the previous push"):
        interp.push(0.5, [[0.0, 0.0]], [[0.0, 0.0]])
