"""Small exact H-polytope operations (``{x : A x <= b}``) used by the middle layer's sets.

The polytope package lacks a Pontryagin difference, its ``esp`` projection fails on these sets and its
``exthull`` claims minimality it does not have, so the few operations the sets need live here, each one
LP-based and exact up to the LP tolerance :data:`LP_TOL`. Polytopes are plain ``(A, b)`` pairs of NumPy
arrays (``A`` of shape ``(m, d)``, ``b`` of shape ``(m,)``); :func:`to_polytope` wraps one as a
:class:`polytope.Polytope` for callers that want that type.
"""

from __future__ import annotations

import numpy as np
import polytope as pc
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

#: Feasibility/optimality tolerance used when comparing LP optima with right-hand sides.
LP_TOL = 1e-9

HPoly = tuple[np.ndarray, np.ndarray]


def normalize(A: np.ndarray, b: np.ndarray) -> HPoly:
    """Scale every row to unit 2-norm and drop all-zero rows that hold (``0 <= b_i``, b_i >= 0).

    Raises:
        ValueError: a zero row with a negative right-hand side (the set is empty).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.asarray(b, dtype=float).reshape(-1)
    norms = np.linalg.norm(A, axis=1)
    zero = norms < 1e-12
    if np.any(b[zero] < -LP_TOL):
        raise ValueError("polytope is empty: a zero row has a negative right-hand side")
    keep = ~zero
    return A[keep] / norms[keep, None], b[keep] / norms[keep]


def dedupe(A: np.ndarray, b: np.ndarray, *, decimals: int = 10) -> HPoly:
    """Normalize, then keep the tightest of rows with the same direction."""
    A, b = normalize(A, b)
    if len(A) == 0:
        return A, b
    keys = np.round(A, decimals)
    order = np.lexsort((b, *keys.T[::-1]))
    A, b, keys = A[order], b[order], keys[order]
    first = np.ones(len(A), dtype=bool)
    first[1:] = np.any(keys[1:] != keys[:-1], axis=1)
    return A[first], b[first]


def _lp_max(c: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[int, float]:
    """(status, max c·x) over ``A x <= b``; status 0 optimal, 2 infeasible, 3 unbounded."""
    res = linprog(-c, A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    if res.status == 0:
        return 0, float(-res.fun)
    return int(res.status), float("inf") if res.status == 3 else float("nan")


def minimal(A: np.ndarray, b: np.ndarray) -> HPoly:
    """Minimal H-representation: remove every redundant row (one LP per row, exact to :data:`LP_TOL`).

    A row ``a·x <= b_i`` is redundant when the maximum of ``a·x`` over the other rows (with this one
    relaxed by 1) stays ``<= b_i + LP_TOL``. Rows are removed one by one, so a pair of identical
    constraints keeps one copy.

    Raises:
        ValueError: the polytope is empty.
    """
    A, b = dedupe(A, b)
    if is_empty(A, b):
        raise ValueError("polytope is empty")
    keep = np.ones(len(A), dtype=bool)
    for i in range(len(A)):
        keep[i] = False
        bi = b.copy()
        bi[i] += 1.0
        rows = keep.copy()
        rows[i] = True
        status, val = _lp_max(A[i], A[rows], bi[rows])
        keep[i] = not (status == 0 and val <= b[i] + LP_TOL)
    return A[keep], b[keep]


def is_empty(A: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``{x : A x <= b}`` is empty (one LP)."""
    res = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    return res.status == 2


def contains_poly(outer: HPoly, inner: HPoly, *, tol: float = 1e-8) -> bool:
    """Whether ``inner ⊆ outer``: for each row of ``outer``, max over ``inner`` is <= its rhs + ``tol``."""
    Ao, bo = outer
    Ai, bi = inner
    for a, beta in zip(Ao, bo, strict=True):
        status, val = _lp_max(a, Ai, bi)
        if status == 2:
            return True
        if status != 0 or val > beta + tol:
            return False
    return True


def chebyshev_center(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius of the largest 2-norm ball inside ``{A x <= b}`` (rows need not be unit)."""
    norms = np.linalg.norm(A, axis=1)
    d = A.shape[1]
    c = np.zeros(d + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.hstack([A, norms[:, None]]), b_ub=b, bounds=[(None, None)] * d + [(0, None)],
                  method="highs")
    if res.status != 0:
        raise ValueError("polytope is empty or unbounded (no Chebyshev centre)")
    return res.x[:d], float(res.x[-1])


def vertices(A: np.ndarray, b: np.ndarray, *, decimals: int = 10) -> np.ndarray:
    """``(k, d)`` vertices of the bounded, full-dimensional polytope ``{A x <= b}`` (qhull, deduplicated).

    Raises:
        ValueError: empty or lower-dimensional polytope (no interior point).
    """
    center, radius = chebyshev_center(A, b)
    if radius <= 1e-10:
        raise ValueError(f"polytope has no interior (Chebyshev radius {radius:.3g})")
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), center)
    pts = hs.intersections
    # qhull reports a degenerate vertex once per simplicial facet; merge numerically equal points.
    _, idx = np.unique(np.round(pts, decimals), axis=0, return_index=True)
    return pts[np.sort(idx)]


def erode_linf(A: np.ndarray, b: np.ndarray, delta: float) -> HPoly:
    """Pontryagin difference ``P ⊖ B_δ`` of ``P = {A x <= b}`` with the L∞ ball of radius ``delta``.

    Exact: ``x ⊕ B_δ ⊆ P`` iff for every row ``a·(x + w) <= b_i`` for all ``|w|∞ <= δ``, and
    ``max_{|w|∞<=δ} a·w = δ‖a‖₁`` (the support function of the L∞ ball is the dual 1-norm).

    Raises:
        ValueError: ``delta`` negative.
    """
    if delta < 0:
        raise ValueError(f"`delta` must be non-negative, got {delta!r}")
    A = np.asarray(A, dtype=float)
    return A.copy(), np.asarray(b, dtype=float) - delta * np.abs(A).sum(axis=1)


def hull_2d(points: np.ndarray) -> HPoly:
    """H-representation (unit rows, one per edge) of the convex hull of ``(k, 2)`` points [m].

    Qhull through :class:`scipy.spatial.ConvexHull` (its facet equations ``n·x + c <= 0`` have unit
    normals); collinear points on an edge do not add rows.

    Raises:
        ValueError: fewer than 3 points, non-finite points, or all points on one line (no area).
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"`points` must be at least 3 finite (x, y) rows, got {pts.tolist()!r}")
    try:
        eq = ConvexHull(pts).equations
    except QhullError as exc:  # degenerate input (collinear points)
        raise ValueError(f"`points` span no area (all on one line?): {pts.tolist()!r}") from exc
    return normalize(eq[:, :2], -eq[:, 2])


def hull_area_2d(points: np.ndarray) -> float:
    """Area [m²] of the convex hull of ``(k, 2)`` points (Qhull; see :func:`hull_2d` for errors)."""
    pts = np.asarray(points, dtype=float)
    hull_2d(pts)  # validates
    return float(ConvexHull(pts).volume)


def to_polytope(A: np.ndarray, b: np.ndarray) -> pc.Polytope:
    """Wrap ``(A, b)`` as a :class:`polytope.Polytope` (already minimal, so marked so)."""
    p = pc.Polytope(np.asarray(A, dtype=float), np.asarray(b, dtype=float), minrep=True, normalize=False)
    return p
