"""L∞ depth into unions of cells, against brute-force oracles on rectangles."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hiercon_mj.contracts.geometry import linf_segment_distance, union_boundary, union_depth
from hiercon_mj.planning.workspace import grid_workspace

WS = grid_workspace(3, 3, cell_size=0.25)


def _rect(name: str) -> tuple[float, float, float, float]:
    v = WS.cell(name).vertices
    return v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max()


def _in_union(p: np.ndarray, rects: list[tuple[float, float, float, float]]) -> np.ndarray:
    ok = np.zeros(len(p), dtype=bool)
    for x0, y0, x1, y1 in rects:
        ok |= (p[:, 0] >= x0 - 1e-12) & (p[:, 0] <= x1 + 1e-12) & (p[:, 1] >= y0 - 1e-12) & (p[:, 1] <= y1 + 1e-12)
    return ok


def _oracle_inside(p: np.ndarray, rects: list[tuple[float, float, float, float]]) -> float:
    """Largest r such that the square of half-width r around p lies in the union (dense sampling + bisection)."""
    g = np.linspace(-1.0, 1.0, 81)
    square = np.array([(a, b) for a in g for b in g])
    lo, hi = 0.0, 0.5
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _in_union(p + mid * square, rects).all():
            lo = mid
        else:
            hi = mid
    return lo


def _oracle_outside(p: np.ndarray, rects: list[tuple[float, float, float, float]]) -> float:
    d = []
    for x0, y0, x1, y1 in rects:
        dx = max(x0 - p[0], 0.0, p[0] - x1)
        dy = max(y0 - p[1], 0.0, p[1] - y1)
        d.append(max(dx, dy))
    return min(d)


PAIRS = [("c11",), ("c11", "c12"), ("c11", "c21"), ("c11", "c22"), ("c22", "c13"), ("c12", "c22")]


@settings(max_examples=60, deadline=None)
@given(pair=st.sampled_from(PAIRS), x=st.floats(-0.1, 0.85), y=st.floats(-0.1, 0.85))
def test_union_depth_matches_brute_force(pair: tuple[str, ...], x: float, y: float) -> None:
    cells = [WS.cell(n) for n in pair]
    rects = [_rect(n) for n in pair]
    p = np.array([x, y])
    got = float(union_depth(p, cells)[0])
    if _in_union(p[None, :], rects)[0]:
        want = _oracle_inside(p, rects)
        # sampling resolution: 1/40 of the radius, plus bisection accuracy
        assert abs(got - want) <= want / 40 + 1e-6, (pair, p, got, want)
    else:
        want = -_oracle_outside(p, rects)
        assert abs(got - want) <= 1e-12, (pair, p, got, want)


def test_shared_edge_is_interior_and_corner_touch_is_not() -> None:
    a, b, d = WS.cell("c11"), WS.cell("c12"), WS.cell("c22")
    # the midpoint of the shared edge of two side neighbours is 0.125 m deep in their union
    assert np.isclose(union_depth(np.array([0.25, 0.125]), [a, b])[0], 0.125)
    # diagonal neighbours touch in one point: depth 0 there, and the union boundary keeps all 8 edges
    assert np.isclose(union_depth(np.array([0.25, 0.25]), [a, d])[0], 0.0)
    assert len(union_boundary([a, d])) == 8
    assert len(union_boundary([a, b])) == 6


def test_linf_segment_distance_closed_form() -> None:
    seg = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    pts = np.array([[0.5, 0.3], [-0.2, 0.1], [1.5, -0.5], [0.5, 0.0]])
    np.testing.assert_allclose(linf_segment_distance(pts, seg), [0.3, 0.2, 0.5, 0.0], atol=1e-12)
    # a diagonal segment: the L∞ distance of (1, 0) to the segment (0,0)-(1,1) is 0.5 (at (0.5, 0.5))
    diag = np.array([[[0.0, 0.0], [1.0, 1.0]]])
    np.testing.assert_allclose(linf_segment_distance(np.array([[1.0, 0.0]]), diag), [0.5], atol=1e-12)
