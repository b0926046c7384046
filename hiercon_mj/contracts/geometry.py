"""L∞ geometry of cells and unions of cells, vectorised over points (the monitors' margins).

The tracking ball B_δ of the thesis is an L∞ ball, so every spatial margin here is an L∞ distance [m]:
a point ``p`` is in ``U ⊖ B_r`` iff the axis-aligned square of half-width ``r`` around ``p`` lies in ``U``,
i.e. iff ``depth(p, U) >= r`` with

    depth(p, U) =  dist_∞(p, complement of U)   for p in U      (how far inside)
                = -dist_∞(p, U)                  for p outside  (how far outside)

For a union of convex cells (``(p_i ∪ p_j)`` of a transition, which is not convex for diagonal neighbours)
the depth is exact: the distance to the complement of a closed set, from inside, is the distance to its
boundary, and the boundary of a union of convex polygons is the part of their edges that lies outside the
other cells' closures; the L∞ point–segment distance is minimised exactly (convex, piecewise linear in the
segment parameter: the minimum is at one of finitely many breakpoints).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from hiercon_mj.planning.workspace import Cell

_TOL = 1e-12


def _halfplanes(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) with ``A x <= b`` for a CCW convex polygon ``(k, 2)``; rows of A are outward normals."""
    v = np.asarray(vertices, dtype=float)
    e = np.roll(v, -1, axis=0) - v
    A = np.column_stack([e[:, 1], -e[:, 0]])
    b = np.einsum("ij,ij->i", A, v)
    return A, b


def _clip_segment(a: np.ndarray, b: np.ndarray, A: np.ndarray, bb: np.ndarray) -> tuple[float, float] | None:
    """Parameter interval ``[s0, s1]`` of the segment a + s (b - a), s in [0, 1], inside {A x <= bb}."""
    d = b - a
    s0, s1 = 0.0, 1.0
    for n, c in zip(A, bb, strict=True):
        num = c - n @ a
        den = n @ d
        tol = 1e-9 * max(1.0, np.abs(n).sum())
        if abs(den) < 1e-15:
            if num < -tol:
                return None
            continue
        s = num / den
        if den > 0:
            s1 = min(s1, s + tol / abs(den))
        else:
            s0 = max(s0, s - tol / abs(den))
        if s0 > s1:
            return None
    return s0, s1


def union_boundary(cells: Sequence[Cell]) -> np.ndarray:
    """``(m, 2, 2)`` boundary segments of the union of closed convex ``cells`` (edges not inside another)."""
    segs: list[list[list[float]]] = []
    polys = [np.asarray(c.vertices, dtype=float) for c in cells]
    hps = [_halfplanes(v) for v in polys]
    for i, v in enumerate(polys):
        k = len(v)
        for e in range(k):
            a, b = v[e], v[(e + 1) % k]
            pieces = [(0.0, 1.0)]
            for j, (A, bb) in enumerate(hps):
                if j == i:
                    continue
                inside = _clip_segment(a, b, A, bb)
                if inside is None:
                    continue
                lo, hi = inside
                nxt = []
                for s0, s1 in pieces:
                    if s0 < lo:
                        nxt.append((s0, min(s1, lo)))
                    if s1 > hi:
                        nxt.append((max(s0, hi), s1))
                pieces = [(s0, s1) for s0, s1 in nxt if s1 - s0 > 1e-12]
            for s0, s1 in pieces:
                segs.append([list(a + s0 * (b - a)), list(a + s1 * (b - a))])
    return np.asarray(segs, dtype=float).reshape(-1, 2, 2)


def linf_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """``(n,)`` L∞ distance from each point ``(n, 2)`` to the nearest of ``segments`` ``(m, 2, 2)``."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(segments) == 0:
        return np.full(len(p), np.inf)
    a = segments[:, 0, :][None, :, :]  # (1, m, 2)
    d = (segments[:, 1, :] - segments[:, 0, :])[None, :, :]
    r = p[:, None, :] - a  # (n, m, 2)
    # f(s) = max(|r_x - s d_x|, |r_y - s d_y|); breakpoints: each term zero, and the two terms equal.
    cands = [np.zeros(r.shape[:2]), np.ones(r.shape[:2])]
    with np.errstate(divide="ignore", invalid="ignore"):
        for num, den in (
            (r[..., 0], d[..., 0]),
            (r[..., 1], d[..., 1]),
            (r[..., 0] - r[..., 1], d[..., 0] - d[..., 1]),
            (r[..., 0] + r[..., 1], d[..., 0] + d[..., 1]),
        ):
            s = np.where(np.abs(den) > _TOL, num / np.where(np.abs(den) > _TOL, den, 1.0), 0.0)
            cands.append(np.clip(s, 0.0, 1.0))
    best = np.full(r.shape[:2], np.inf)
    for s in cands:
        f = np.maximum(np.abs(r[..., 0] - s * d[..., 0]), np.abs(r[..., 1] - s * d[..., 1]))
        best = np.minimum(best, f)
    return best.min(axis=1)


def inside_any(points: np.ndarray, cells: Sequence[Cell], *, tol: float = 1e-12) -> np.ndarray:
    """``(n,)`` bool: the point lies in the closure of at least one cell."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.zeros(len(p), dtype=bool)
    for c in cells:
        A, b = _halfplanes(c.vertices)
        out |= np.all(p @ A.T <= b + tol * np.abs(A).sum(axis=1), axis=1)
    return out


class UnionDepth:
    """Signed L∞ depth into the union of ``cells`` (see the module docstring); build once, call often."""

    def __init__(self, cells: Sequence[Cell]) -> None:
        if not cells:
            raise ValueError("`cells` must name at least one cell")
        self.cells = tuple(cells)
        self.boundary = union_boundary(self.cells)
        self.edges = np.concatenate(
            [np.stack([c.vertices, np.roll(c.vertices, -1, axis=0)], axis=1) for c in self.cells]
        ).astype(float)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """``(n,)`` depth [m] of points ``(n, 2)`` (or one point ``(2,)`` → ``(1,)``)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        inside = inside_any(p, self.cells)
        out = np.empty(len(p))
        if inside.any():
            out[inside] = linf_segment_distance(p[inside], self.boundary)
        if (~inside).any():
            out[~inside] = -linf_segment_distance(p[~inside], self.edges)
        return out


@lru_cache(maxsize=4096)
def _cached(cells: tuple[Cell, ...]) -> UnionDepth:
    return UnionDepth(cells)


def union_depth(points: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
    """Signed L∞ depth [m] of ``points`` ``(n, 2)`` into the union of ``cells`` (cached per cell tuple)."""
    return _cached(tuple(cells))(points)
