"""The interpolator at starts and stops: one-sided windows, so the reference never moves backwards.

A symmetric corner-rounding window at a knot where the robot starts from rest (stops) moves the reference
backwards just before (overshoots just after) the knot; these tests check the one-sided shape that
replaces it: direction of motion, C³ joins, through the knot, its deviation constant (attained), its
acceleration/jerk constants (attained), on synthetic rest-to-rest trajectories and on the MPC's own.
"""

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
    ONE_SIDED_ACCEL_CONSTANT,
    ONE_SIDED_DEVIATION_CONSTANT,
    ONE_SIDED_JERK_CONSTANT,
    ONE_SIDED_PEAK_FRACTION,
    REST_RATIO,
    START,
    STOP,
    SYMMETRIC,
    SYMMETRIC_DEVIATION_CONSTANT,
    StreamingInterpolator,
    deviation_bound,
    interpolate,
    knot_deviation_bound,
    knot_shape,
)

#: max(-h')/2 of the symmetric shape: how far its velocity overshoots past the segment slopes.
M_OVER = 0.1436515


def state(interp: StreamingInterpolator, t: float) -> np.ndarray:
    r = interp.evaluate(t)
    return np.array([r.p, r.dp, r.ddp, r.dddp])


def rest_to_rest(rng: np.random.Generator, *, moves: int, period: float, dv_max: float,
                 direction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Double-integrator points/velocities (p[k+1] = p[k] + T v[k]) of ``moves`` motions, each from rest
    to rest (speed profile ≥ 0 along one direction per move, |Δv| ≤ dv_max), with rest knots between."""
    v_list: list[np.ndarray] = [np.zeros(2)] * int(rng.integers(1, 3))
    for _ in range(moves):
        d = direction if direction is not None else np.array([math.cos(a := rng.uniform(0, 2 * math.pi)),
                                                              math.sin(a)])
        n_up = int(rng.integers(1, 5))
        up = rng.uniform(0.1, 1.0, size=n_up) * dv_max
        down = rng.permutation(up)  # the same total change back to 0, in another order
        speeds = np.r_[np.cumsum(up), np.sum(up) - np.cumsum(down)]
        speeds[-1] = 0.0
        v_list += [s * d for s in speeds]
        v_list += [np.zeros(2)] * int(rng.integers(1, 3))
    vel = np.array(v_list)
    pts = np.vstack([np.zeros(2), np.cumsum(period * vel[:-1], axis=0)]) + np.array([0.3, 0.4])
    return pts, vel


def oracle_linear(t0: float, period: float, pts: np.ndarray, vel: np.ndarray, t: float) -> np.ndarray:
    tk = t0 + period * np.arange(len(pts))
    if t >= tk[-1]:
        return pts[-1] + vel[-1] * (t - tk[-1])
    if t <= tk[0]:
        return pts[0] + vel[0] * (t - tk[0])
    return np.array([np.interp(t, tk, pts[:, 0]), np.interp(t, tk, pts[:, 1])])


def test_one_sided_constants_match_their_closed_forms():
    s = np.linspace(0.0, 1.0, 400001)
    g = 80 * s**3 - 225 * s**4 + 216 * s**5 - 70 * s**6
    d = -s * (1 - s) ** 4 * (10 * s**2 + 4 * s + 1)
    # G: zero with two derivatives at 0, one with two derivatives at 1, unit mean, never negative
    assert g.min() >= 0.0 and np.trapezoid(g, s) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(np.gradient(d, s)[1:-1], g[1:-1] - 1.0, atol=1e-8)  # D' = G - 1
    sd = ONE_SIDED_PEAK_FRACTION
    assert 70 * sd**3 - 6 * sd**2 - 3 * sd - 1 == pytest.approx(0.0, abs=1e-13)
    assert pytest.approx(-d.min() / 2, rel=1e-10) == ONE_SIDED_DEVIATION_CONSTANT
    assert pytest.approx(0.1134218, abs=1e-7) == ONE_SIDED_DEVIATION_CONSTANT
    g1 = np.gradient(g, s)
    g2 = np.gradient(g1, s)
    assert pytest.approx(2 * np.abs(g1).max(), rel=1e-6) == ONE_SIDED_ACCEL_CONSTANT
    assert pytest.approx(4 * np.abs(g2).max(), rel=1e-4) == ONE_SIDED_JERK_CONSTANT
    # the exported maxima cover both shapes
    assert max(ONE_SIDED_DEVIATION_CONSTANT, SYMMETRIC_DEVIATION_CONSTANT) == DEVIATION_CONSTANT
    assert ACCEL_CONSTANT == ONE_SIDED_ACCEL_CONSTANT and JERK_CONSTANT == ONE_SIDED_JERK_CONSTANT
    assert deviation_bound(0.5, 2.0, 0.1) == pytest.approx(ONE_SIDED_DEVIATION_CONSTANT * 0.1)


def test_knot_shape_rule():
    assert knot_shape((0.0, 0.0), (0.1, 0.0)) == START
    assert knot_shape((0.0, 0.1), (0.0, 0.0)) == STOP
    assert knot_shape((0.0, 0.0), (0.0, 0.0)) == SYMMETRIC
    assert knot_shape((0.1, 0.0), (0.0, 0.1)) == SYMMETRIC
    assert knot_shape((0.0, 0.25 * 0.2), (0.2, 0.0)) == START  # |s_in| = ρ |s_out| exactly
    assert knot_shape((0.0, 0.26 * 0.2), (0.2, 0.0)) == SYMMETRIC
    assert REST_RATIO == 0.25
    assert knot_deviation_bound(1.0, 1.0, (0.0, 0.0), (0.03, 0.04)) == pytest.approx(
        ONE_SIDED_DEVIATION_CONSTANT * 0.05)
    assert knot_deviation_bound(1.0, 1.0, (0.03, 0.0), (0.0, 0.04)) == pytest.approx(
        SYMMETRIC_DEVIATION_CONSTANT * 0.05)


@pytest.mark.parametrize("alpha", [0.2, 0.6, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_from_rest_the_reference_never_moves_backwards(alpha, seed):
    """Around every start and stop knot of random 2-D rest-to-rest trajectories ⟨ṗ(t), p_{k+1} - p_k⟩ ≥ 0
    (the moving segment); the reference stays exactly at the rest point until the start knot and
    reaches the stop point exactly at the stop knot with zero velocity. (The symmetric shape moves
    backwards by ≈ 0.027 αT |Δv| here.)"""
    rng = np.random.default_rng(seed)
    T = 1.0
    pts, vel = rest_to_rest(rng, moves=3, period=T, dv_max=0.05)
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, vel)
    seg = np.diff(pts, axis=0)
    w = alpha * T / 2
    n_start = n_stop = 0
    for k in range(1, len(pts) - 1):
        s_in, s_out = seg[k - 1] / T, seg[k] / T
        if np.all(s_in == 0.0) and np.any(s_out != 0.0):
            move, n_start = seg[k], n_start + 1
        elif np.all(s_out == 0.0) and np.any(s_in != 0.0):
            move, n_stop = seg[k - 1], n_stop + 1
        else:
            continue
        for t in np.linspace(k * T - w, k * T + w, 801):
            r = interp.evaluate(float(t))
            assert np.dot(r.dp, move) >= 0.0, (k, t, r.dp, move)
            if np.all(s_in == 0.0) and t <= k * T:  # at rest until the start
                assert r.p == tuple(pts[k]) and r.dp == (0.0, 0.0)
            if np.all(s_out == 0.0) and t >= k * T:  # at rest from the stop on
                assert r.p == pytest.approx(tuple(pts[k]), abs=1e-15) and r.dp == (0.0, 0.0)
    assert n_start == 3 and n_stop == 3


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), alpha=st.floats(0.05, 1.0), period=st.floats(0.2, 2.0))
def test_straight_rest_to_rest_moves_make_monotone_progress(seed, alpha, period):
    """Collinear moves with speeds ≥ 0: the reference's progress along the line never decreases
    (anywhere, not only at the rest knots), and the deviation from x̄ stays within the per-knot bounds."""
    rng = np.random.default_rng(seed)
    d = np.array([0.6, -0.8])
    pts, vel = rest_to_rest(rng, moves=2, period=period, dv_max=0.05, direction=d)
    interp = StreamingInterpolator(period, alpha)
    interp.push(0.0, pts, vel)
    slopes = np.vstack([vel[:1], np.diff(pts, axis=0) / period, vel[-1:]])
    K = len(pts)
    for t in np.linspace(-0.5 * period, (K - 0.5) * period, 40 * K):
        r = interp.evaluate(float(t))
        assert np.dot(r.dp, d) >= -1e-15, (t, r.dp)
        k = min(max(round(t / period), 0), K - 1)
        bound = knot_deviation_bound(alpha, period, slopes[k], slopes[k + 1])
        dev = np.linalg.norm(np.array(r.p) - oracle_linear(0.0, period, pts, vel, float(t)))
        assert dev <= bound * (1 + 1e-9) + 1e-15


@pytest.mark.parametrize("kind", ["start", "stop"])
@pytest.mark.parametrize("alpha", [0.3, 1.0])
def test_one_sided_window_is_c3_through_the_knot_and_its_bounds_are_attained(kind, alpha):
    T = 0.8
    move = np.array([0.04, -0.03])  # |Δv| per component: 0.04, 0.03
    rest = np.zeros(2)
    vel = np.array([rest, move, move] if kind == "start" else [move, rest, rest])
    pts = np.vstack([np.zeros(2), np.cumsum(T * vel[:-1], axis=0)])
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, vel)
    assert interp._curve.shape[1] == (START if kind == "start" else STOP)
    w = alpha * T / 2
    dv = np.abs(move)
    # through the knot, with the incoming slope's (start) / outgoing slope's (stop) velocity there
    r = interp.evaluate(T)
    np.testing.assert_allclose(r.p, pts[1], atol=1e-15)
    np.testing.assert_allclose(r.dp, vel[0] if kind == "start" else vel[1], atol=1e-15)
    # C³ at the knot and both window edges: over ±ε each level moves by at most 2ε × the next level's
    # bound (the 4th derivative is ≤ max|G⁗| |Δv| / w³ = 480 |Δv| / w³); a jump would be O(|Δv| / w²)
    eps = 1e-9
    for t in (T - w, T, T + w):
        jump = np.abs(state(interp, t + eps) - state(interp, t - eps))
        assert jump.max() <= 2 * eps * 480 * dv.max() / w**3 * 1.01 + 1e-12, (t, jump)
    # derivatives are the derivatives
    for t in np.linspace(T - w, T + w, 37)[1:-1]:
        fd = (state(interp, t + 1e-6) - state(interp, t - 1e-6)) / 2e-6
        np.testing.assert_allclose(fd[:3], state(interp, t)[1:], atol=2e-5 * (1 + 1 / w**3))
    # deviation ≤ c₁ α T |Δv| componentwise, attained at σ_d w on the window's side
    bound = ONE_SIDED_DEVIATION_CONSTANT * alpha * T * dv
    worst = np.zeros(2)
    for t in np.linspace(T - w, T + w, 2001):
        dev = np.abs(np.array(interp.evaluate(float(t)).p) - oracle_linear(0.0, T, pts, vel, float(t)))
        assert np.all(dev <= bound * (1 + 1e-9) + 1e-16)
        worst = np.maximum(worst, dev)
    t_peak = T + ONE_SIDED_PEAK_FRACTION * w if kind == "start" else T - ONE_SIDED_PEAK_FRACTION * w
    dev = np.abs(np.array(interp.evaluate(t_peak).p) - oracle_linear(0.0, T, pts, vel, t_peak))
    np.testing.assert_allclose(dev, bound, rtol=1e-9)
    # the window is one-sided: x = x̄ on the other side
    other = np.linspace(T - w, T, 50) if kind == "start" else np.linspace(T, T + w, 50)
    for t in other:
        np.testing.assert_allclose(interp.evaluate(float(t)).p, oracle_linear(0.0, T, pts, vel, float(t)),
                                   atol=1e-16)
    # acceleration and jerk peaks: bounded by the constants and attained (at independent closed forms)
    s_acc = (37 - math.sqrt(249)) / 70
    s_jerk = min(r.real for r in np.roots([70, -108, 45, -4]) if abs(r.imag) < 1e-12 and 0.4 < r.real < 0.7)
    acc = ONE_SIDED_ACCEL_CONSTANT * dv / (alpha * T)
    jerk = ONE_SIDED_JERK_CONSTANT * dv / (alpha * T) ** 2
    for t in np.linspace(T - w, T + w, 2001):
        r = interp.evaluate(float(t))
        assert np.all(np.abs(r.ddp) <= acc * (1 + 1e-9)) and np.all(np.abs(r.dddp) <= jerk * (1 + 1e-9))
    sign = 1.0 if kind == "start" else -1.0
    np.testing.assert_allclose(np.abs(interp.evaluate(T + sign * s_acc * w).ddp), acc, rtol=1e-9)
    np.testing.assert_allclose(np.abs(interp.evaluate(T + sign * s_jerk * w).dddp), jerk, rtol=1e-8)
    # the speed peaks at G(4/7) = 1.6603 |Δv| inside the window, along the move
    r = interp.evaluate(T + sign * 4 / 7 * w)
    np.testing.assert_allclose(np.array(r.dp), 1.660260606 * move, rtol=1e-8)


@settings(max_examples=40, deadline=None)
@given(
    s_in=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
    s_out=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
    alpha=st.floats(0.1, 1.0),
)
def test_symmetric_knots_keep_the_direction_of_travel(s_in, s_out, alpha):
    """Where the symmetric shape is kept (|s_in| > ρ|s_out| and |s_out| > ρ|s_in|), the overshooting part
    of the window (|τ| > u* w) keeps ≥ (1 - 3m) of the adjacent segment's speed along it (docstring)."""
    s_in, s_out = np.array(s_in), np.array(s_out)
    a, b = math.hypot(*s_in), math.hypot(*s_out)  # (as knot_shape: no underflow for tiny slopes)
    T = 1.0
    pts = np.array([[0.0, 0.0], T * s_in, T * (s_in + s_out)])
    interp = StreamingInterpolator(T, alpha)
    interp.push(0.0, pts, np.array([s_in, s_in, s_out]))
    shape = knot_shape(s_in, s_out)
    assert shape == interp._curve.shape[1]
    w = alpha * T / 2
    u_star = (math.sqrt(10) - 1) / 9
    for u in np.linspace(u_star, 1.0, 60):
        before = np.array(interp.evaluate(T - u * w).dp)
        after = np.array(interp.evaluate(T + u * w).dp)
        if shape == SYMMETRIC and a > 0 and b > 0:
            assert before @ s_in / a >= (1 - 3 * M_OVER) * a - 1e-12
            assert after @ s_out / b >= (1 - 3 * M_OVER) * b - 1e-12
        elif shape == START:  # velocity (1 - G) s_in + G s_out: along s_out never worse than s_in's
            assert after @ s_out / b >= -a - 1e-12
        elif shape == STOP:
            assert before @ s_in / a >= -b - 1e-12


def test_streaming_rest_to_rest_consistent_pushes_equal_one_batch():
    """Receding pushes of a rest-to-rest trajectory (shapes decided per push) give the batch curve."""
    rng = np.random.default_rng(7)
    T, alpha = 1.0, 1.0
    pts, vel = rest_to_rest(rng, moves=2, period=T, dv_max=0.05)
    n = len(pts) - 1
    interp = StreamingInterpolator(T, alpha)
    times = np.arange(0.0, n - 0.5, 0.05)
    got = []
    j = 0
    for t in times:
        while j * T <= t + 1e-12 and j < n:
            interp.push(j * T, pts[j:j + 6], vel[j:j + 6])
            assert interp.handover_gap < 1e-12
            j += 1
        got.append(state(interp, float(t)))
    batch = interpolate(T, alpha, 0.0, pts, vel, times)
    np.testing.assert_allclose(np.array(got), batch, atol=1e-12)


@pytest.fixture(scope="module")
def mpc_setup(tmp_path_factory):
    from hiercon_mj.mpc import MpcConfig, TransitionMpc
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.sets import compute_sets

    ws = grid_workspace(2, 3)
    cfg = MpcConfig()
    sets = compute_sets(ws, cfg, cache_dir=tmp_path_factory.getbasetemp() / "hiercon_sets_cache_rest")
    return ws, cfg, sets, TransitionMpc(ws, sets, cfg)


@pytest.mark.parametrize("alpha", [0.5, 1.0])
def test_mpc_transitions_from_rest_never_reverse_at_start_and_stop_knots(mpc_setup, alpha):
    """The MPC's own predictions from rest at a cell centre, every grid transition: around each start knot
    (|s_in| ≤ ρ|s_out|) ⟨ṗ, ŝ_out⟩ ≥ -|s_in| (no worse than the segment the robot comes from: ≥ 0 from
    rest), around each stop knot ⟨ṗ, ŝ_in⟩ ≥ -|s_out|, and the first move is a start from exact rest."""
    ws, cfg, sets, mpc = mpc_setup
    T = cfg.period
    w = alpha * T / 2
    checked = 0
    for ci in ws.names:
        for cj in ws.names:
            if cj == ci or not sets.feasible(ci, cj):
                continue
            res = mpc.step(np.r_[ws.cell(ci).center, 0.0, 0.0], (ci, cj), 0)
            assert res.success, (ci, cj, res.reason)
            pts, vel = res.states[:, :2], res.states[:, 2:]
            interp = StreamingInterpolator(T, alpha)
            interp.push(0.0, pts, vel)
            slopes = np.vstack([vel[:1], np.diff(pts, axis=0) / T, vel[-1:]])
            first = next(k for k in range(len(pts)) if np.linalg.norm(slopes[k + 1]) > 1e-6)
            assert knot_shape(slopes[first], slopes[first + 1]) == START
            for k in range(len(pts)):
                s_in, s_out = slopes[k], slopes[k + 1]
                shape = knot_shape(s_in, s_out)
                if shape == SYMMETRIC:
                    continue
                ref_dir, other = (s_out, s_in) if shape == START else (s_in, s_out)
                unit = ref_dir / np.linalg.norm(ref_dir)
                for t in np.linspace(k * T - w, k * T + w, 201):
                    r = interp.evaluate(float(t))
                    assert np.dot(r.dp, unit) >= -np.linalg.norm(other) - 1e-12, (ci, cj, k, t)
                checked += 1
    assert checked >= 14
