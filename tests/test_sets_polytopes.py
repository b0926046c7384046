"""H-polytope helpers: erosion by the L∞ ball, redundancy removal, vertices, inclusion (closed forms)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiercon_mj.sets.hpoly import contains_poly, dedupe, erode_linf, hull_2d, minimal, vertices


def _box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = len(lo)
    A = np.vstack([np.eye(d), -np.eye(d)])
    return A, np.concatenate([hi, -lo])


def test_erode_square_by_linf_ball_is_the_shrunk_square():
    A, b = _box(np.zeros(2), np.full(2, 0.25))
    Ae, be = erode_linf(A, b, 0.01)
    V = vertices(Ae, be)
    expected = np.array(list(itertools.product([0.01, 0.24], repeat=2)))
    assert sorted(map(tuple, np.round(V, 12))) == sorted(map(tuple, expected))


@settings(max_examples=25, deadline=None)
@given(st.integers(min_value=0, max_value=10_000), st.floats(min_value=0.001, max_value=0.05))
def test_erosion_of_a_random_polygon_is_exact(seed, delta):
    """x ∈ P ⊖ B_δ iff all 4 corners of x + [-δ, δ]² are in P (P convex): check at the eroded vertices."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, size=(8, 2))
    A, b = hull_2d(pts)
    Ae, be = erode_linf(A, b, delta)
    corners = np.array(list(itertools.product([-delta, delta], repeat=2)))
    for v in vertices(Ae, be):
        worst = max(float(np.max(A @ (v + c) - b)) for c in corners)
        assert worst <= 1e-9  # inside P
        assert worst >= -1e-9  # and touching: the erosion is not more conservative than needed


def test_minimal_removes_exactly_the_redundant_rows():
    A, b = _box(np.zeros(2), np.ones(2))
    extra_A = np.array([[1.0, 1.0], [1.0, 1.0], [2.0, 0.0], [1.0, 1.0]])
    extra_b = np.array([5.0, 2.0, 2.0, 1.5])  # redundant, touching corner (redundant), duplicate, cutting
    Am, bm = minimal(np.vstack([A, extra_A]), np.concatenate([b, extra_b]))
    assert len(Am) == 5  # 4 box rows + the cutting row x + y <= 1.5
    rows = {tuple(np.round(np.append(a, beta), 9)) for a, beta in zip(Am, bm, strict=True)}
    s = 1 / np.sqrt(2)
    assert tuple(np.round([s, s, 1.5 * s], 9)) in rows


def test_minimal_rejects_an_empty_polytope():
    with pytest.raises(ValueError, match="empty"):
        minimal(np.array([[1.0], [-1.0]]), np.array([0.0, -1.0]))


def test_vertices_of_a_4d_box_and_inclusion():
    A, b = _box(-np.ones(4), np.ones(4))
    V = vertices(A, b)
    assert len(V) == 16
    assert np.allclose(np.abs(V), 1.0)
    small = _box(-0.5 * np.ones(4), 0.5 * np.ones(4))
    assert contains_poly((A, b), small)
    assert not contains_poly(small, (A, b))


def test_dedupe_keeps_the_tightest_parallel_row():
    A = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    b = np.array([3.0, 2.0, 1.0])
    Ad, bd = dedupe(A, b)
    assert len(Ad) == 2
    assert np.isclose(bd[np.argmax(Ad[:, 0])], 1.0)


def test_hull_2d_rows_area_and_degenerate_input():
    from hiercon_mj.sets.hpoly import hull_area_2d

    # a 2 × 1 rectangle given with an edge midpoint and an interior point: 4 unit rows, area 2
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0], [0.7, 0.4]])
    A, b = hull_2d(pts)
    assert len(A) == 4 and np.allclose(np.linalg.norm(A, axis=1), 1.0)
    assert sorted(map(tuple, np.round(vertices(A, b), 12))) == [(0.0, 0.0), (0.0, 1.0), (2.0, 0.0), (2.0, 1.0)]
    assert hull_area_2d(pts) == pytest.approx(2.0, rel=1e-12)
    with pytest.raises(ValueError, match="`points` span no area"):
        hull_2d(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
    with pytest.raises(ValueError, match="`points` must be at least 3"):
        hull_2d(np.array([[0.0, 0.0], [1.0, 1.0]]))
