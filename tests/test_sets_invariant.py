"""Maximal control invariant sets: closed form vs fixed point, invariance and maximality by LPs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from hiercon_mj.sets.dynamics import double_integrator, prediction_matrices
from hiercon_mj.sets.hpoly import chebyshev_center, contains_poly, erode_linf, hull_2d, vertices
from hiercon_mj.sets.invariant import (
    axis_box,
    invariant_box,
    invariant_fixed_point,
    maximal_invariant,
    state_set,
)

T, VMAX, DELTA = 1.0, 0.5, 0.01
#: LP feasibility tolerance used by the invariance checks [m, m/s].
TOL = 1e-8


def _square(x0: float = 0.0, y0: float = 0.0, size: float = 0.25):
    return erode_linf(*hull_2d(np.array([[x0, y0], [x0 + size, y0], [x0 + size, y0 + size], [x0, y0 + size]])),
                      DELTA)


def _one_step_input_exists(C, x, period, dv_max):
    """LP: is there |u|∞ <= dv_max with A x + B u ∈ C (within TOL)?"""
    A, B = double_integrator(period)
    H, h = C
    res = linprog(np.zeros(2), A_ub=H @ B, b_ub=h - H @ A @ x + TOL, bounds=[(-dv_max, dv_max)] * 2,
                  method="highs")
    return res.status == 0


def _can_stay(K, x, *, period, dv_max, steps):
    """LP: an input sequence keeping x[1..steps] in K × V exists (finite-horizon necessary condition)."""
    Phi, Gamma = prediction_matrices(period, steps)
    Ax, bx = state_set(K, VMAX)
    G = np.vstack([Ax @ Gamma[k] for k in range(1, steps + 1)])
    h = np.concatenate([bx - Ax @ Phi[k] @ x for k in range(1, steps + 1)])
    res = linprog(np.zeros(2 * steps), A_ub=G, b_ub=h, bounds=[(-dv_max, dv_max)] * (2 * steps), method="highs")
    return res.status == 0


@pytest.mark.parametrize(("dv_max", "period"), [(0.05, 1.0), (0.1, 1.0), (0.05, 0.5), (0.02, 1.0)])
@pytest.mark.slow
def test_closed_form_box_equals_the_fixed_point_iteration(dv_max, period):
    K = _square()
    closed = invariant_box(axis_box(K), period=period, v_max=VMAX, dv_max=dv_max)
    fixed, iterations = invariant_fixed_point(K, period=period, v_max=VMAX, dv_max=dv_max)
    assert iterations >= 2
    assert contains_poly(closed, fixed, tol=1e-8)
    assert contains_poly(fixed, closed, tol=1e-8)


@pytest.mark.parametrize("dv_max", [0.05, 0.009])
@pytest.mark.slow
def test_box_invariant_set_is_control_invariant_from_every_vertex(dv_max):
    C = invariant_box(axis_box(_square(0.25, 0.5)), period=T, v_max=VMAX, dv_max=dv_max)
    V = vertices(*C)
    assert len(V) >= 16
    bad = [v for v in V if not _one_step_input_exists(C, v, T, dv_max)]
    assert not bad, f"{len(bad)} vertices of C_p have no invariance input, e.g. {bad[0]}"


@pytest.mark.parametrize("pts", [
    [[0.0, 0.0], [0.25, 0.0], [0.25, 0.25]],
    [[0.0, 0.0], [0.3, 0.0], [0.35, 0.2], [0.1, 0.3]],
])
@pytest.mark.slow
def test_fixed_point_for_non_box_cells_is_invariant_and_maximal(pts):
    dv = 0.1
    K = erode_linf(*hull_2d(np.array(pts)), DELTA)
    C, method = maximal_invariant(K, period=T, v_max=VMAX, dv_max=dv)
    assert method.startswith("fixed point")
    assert contains_poly(state_set(K, VMAX), C)
    for v in vertices(*C):
        assert _one_step_input_exists(C, v, T, dv)
    _assert_facets_are_tight(C, K, dv)


def _assert_facets_are_tight(C, K, dv_max, *, eps=2e-3, steps=40):
    """Maximality: just outside every facet of C (by eps along its normal) no 40-step admissible
    trajectory stays in K × V, while at the facet's centre one does."""
    A, b = C
    for i in range(len(A)):
        others = np.delete(np.arange(len(A)), i)
        # centre of facet i: Chebyshev centre of {a_i x = b_i} ∩ others, via the relaxed LP
        Af = np.vstack([A[others], A[i], -A[i]])
        bf = np.concatenate([b[others], [b[i], -b[i] + 1e-12]])
        try:
            c, _ = chebyshev_center(Af, bf)
        except ValueError:
            continue
        assert _can_stay(K, c, period=T, dv_max=dv_max, steps=steps)
        out = c + eps * A[i] / np.linalg.norm(A[i])
        if np.all(state_set(K, VMAX)[0] @ out <= state_set(K, VMAX)[1]):
            assert not _can_stay(K, out, period=T, dv_max=dv_max, steps=steps), f"facet {i} of C is not tight"


def test_box_invariant_set_is_maximal():
    K = _square()
    C = invariant_box(axis_box(K), period=T, v_max=VMAX, dv_max=0.05)
    _assert_facets_are_tight(C, K, 0.05)


@settings(max_examples=30, deadline=None)
@given(st.floats(min_value=0.0, max_value=0.5), st.floats(min_value=0.004, max_value=0.2))
def test_one_axis_braking_distance_matches_simulation(v, dv):
    """The closed form's per-axis rows say: from p = b - T S(v) with speed v one just stops at b."""
    from hiercon_mj.sets.invariant import braking_pieces

    S_rows = max((m + 1) * v - dv * m * (m + 1) / 2 for m in range(braking_pieces(VMAX, dv)))
    p, vel, top = 0.0, v, 0.0
    while vel > 0:
        p += T * vel
        top = max(top, p)
        vel -= min(vel, dv)
    assert abs(max(S_rows, 0.0) * T - top) <= 1e-9


def test_axis_box_detection():
    assert axis_box(_square(1.0, 2.0)) == pytest.approx((1.01, 1.24, 2.01, 2.24))
    tri = erode_linf(*hull_2d(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])), DELTA)
    assert axis_box(tri) is None
