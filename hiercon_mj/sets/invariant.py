"""Maximal control invariant sets of the middle layer's double integrator.

Model (thesis appendix A), state ``x = (px, py, vx, vy)`` [m, m, m/s, m/s], input ``u`` [m/s per step]::

    x[k+1] = [[I, T I], [0, I]] x[k] + [[0], [I]] u[k]
    state set  X = K × V,  K = p ⊖ B_δ (a convex polygon),  V = {|vx| + |vy| <= v_max}
    input set  U = {|u|∞ <= dv_max}

``C = maximal control invariant set in X``: the largest set with ``∀x ∈ C ∃u ∈ U: Ax + Bu ∈ C``.

Two constructions, which the tests compare with each other:

* :func:`invariant_box` — closed form when ``K`` is an axis-aligned rectangle (grid cells); the proof is
  in its docstring.
* :func:`invariant_fixed_point` — the general algorithm (Borrelli–Bemporad–Morari, ch. 10):
  ``Ω_0 = X``, ``Ω_{k+1} = Pre(Ω_k) ∩ Ω_k`` with ``Pre(Ω) = {x : ∃u ∈ U, Ax + Bu ∈ Ω}`` computed exactly by
  Fourier–Motzkin elimination of the two input coordinates, with LP redundancy removal after each
  elimination. Convergence is detected when ``Ω_{k+1} ⊇ Ω_k`` (one LP per facet of ``Ω_{k+1}``, maximising
  it over ``Ω_k``); then ``Ω_k`` is control invariant (``Ω_k ⊆ Pre(Ω_k)``) and, since every ``Ω_k`` contains
  the maximal invariant set, it is the maximal one.
"""

from __future__ import annotations

import math

import numpy as np

from hiercon_mj.sets.hpoly import LP_TOL, HPoly, contains_poly, dedupe, minimal

#: Rows of the velocity set ``|vx| + |vy| <= v_max`` (times v_max on the right).
_VEL_ROWS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])


def state_set(K: HPoly, v_max: float) -> HPoly:
    """``X = K × V`` as a 4-D H-polytope (position rows of ``K``, the four 1-norm velocity rows)."""
    Ak, bk = K
    A = np.vstack([np.hstack([Ak, np.zeros((len(Ak), 2))]), np.hstack([np.zeros((4, 2)), _VEL_ROWS])])
    b = np.concatenate([bk, np.full(4, v_max)])
    return A, b


def axis_box(K: HPoly, *, tol: float = 1e-9) -> tuple[float, float, float, float] | None:
    """``(xmin, xmax, ymin, ymax)`` if ``K`` is an axis-aligned rectangle, else ``None``."""
    A, b = dedupe(*K)
    if len(A) != 4:
        return None
    bounds: dict[tuple[int, int], float] = {}
    for a, beta in zip(A, b, strict=True):
        axis = int(np.argmax(np.abs(a)))
        if abs(abs(a[axis]) - 1.0) > tol or abs(a[1 - axis]) > tol:
            return None
        bounds[(axis, int(np.sign(a[axis])))] = beta
    if len(bounds) != 4:
        return None
    return -bounds[(0, -1)], bounds[(0, 1)], -bounds[(1, -1)], bounds[(1, 1)]


def braking_pieces(v_max: float, dv_max: float) -> int:
    """Number ``M + 1`` of affine pieces of the braking distance ``S(v)`` on ``0 <= v <= v_max``."""
    return max(1, math.ceil(v_max / dv_max - 1e-12))


def invariant_box(box: tuple[float, float, float, float], *, period: float, v_max: float,
                  dv_max: float) -> HPoly:
    """Closed-form maximal control invariant set for ``K = [a_x, b_x] × [a_y, b_y]`` (minimal H-rep).

    ``box = (a_x, b_x, a_y, b_y)`` [m]; ``period`` T [s]; bounds as in the module docstring.

    Claim: ``C = C_x × C_y ∩ (R² × V)`` where, per axis with bounds ``[a, b]``,
    ``C_1 = {(p, v) : a <= p <= b, |v| <= v_max, p + T S(v) <= b, p - T S(-v) >= a}`` and
    ``S(v) = Σ_{i>=0} max(v - i dv_max, 0)`` for ``v >= 0`` (``S = 0`` for ``v <= 0``) is the distance
    travelled (per unit T) while braking at full rate.

    Proof.
    (1) 1-D: from ``(p, v)`` with ``v > 0`` any admissible input gives ``v_i >= v - i dv_max``, so the
    position after ``k`` steps is ``>= p + T Σ_{i<k} (v - i dv_max)``; the largest such bound over ``k`` is
    ``p + T S(v)``, and full braking (``u = -min(v_i, dv_max)``) attains it while the position only grows
    (``>= p >= a``). Hence staying in ``[a, b]`` forever is possible iff ``p + T S(v) <= b``; the case
    ``v < 0`` is the mirror image. So ``C_1`` is the maximal invariant set of one axis under ``|v| <= v_max``.
    (2) Outer bound: a trajectory of the 4-D system that stays in ``X`` projects on each axis to an
    admissible 1-D trajectory with ``|v| <= v_max`` staying in ``[a, b]``, so ``C ⊆ C_x × C_y ∩ (R² × V)``.
    (3) Invariance of the right-hand side: apply full braking on both axes. Each axis stays in its
    ``C_1`` (the braking trajectory from the successor is the tail of the one from the state), and
    ``|v_i|`` does not grow on either axis, so ``|vx| + |vy| <= v_max`` keeps holding. By (2) and (3) the
    right-hand side is invariant and contains every invariant set: it is ``C``.
    (4) H-representation: ``S`` is continuous, convex and piecewise affine with pieces
    ``S_m(v) = (m + 1) v - dv_max m (m + 1)/2`` on ``[m dv_max, (m+1) dv_max]``, so ``S = max_m S_m`` on
    ``v >= 0``; for ``v <= 0`` each ``p + T S_m(v) <= b`` is implied by ``p <= b``. Hence
    ``p + T S(v) <= b`` ⇔ ``p + T (m+1) v <= b + T dv_max m(m+1)/2`` for ``m = 0 .. M`` with
    ``M = ceil(v_max/dv_max) - 1`` (larger ``m`` pieces lie beyond ``v_max``). The same rows with ``-v`` give
    the lower side. Redundant rows are then removed by LP.
    """
    ax, bx, ay, by = box
    if not (ax < bx and ay < by):
        raise ValueError(f"`box` must have a < b on both axes, got {box!r}")
    rows: list[np.ndarray] = []
    rhs: list[float] = []
    for axis, (lo, hi) in enumerate(((ax, bx), (ay, by))):
        e_p = np.zeros(4)
        e_p[axis] = 1.0
        e_v = np.zeros(4)
        e_v[2 + axis] = 1.0
        rows += [e_p, -e_p]
        rhs += [hi, -lo]
        for m in range(braking_pieces(v_max, dv_max)):
            slack = period * dv_max * m * (m + 1) / 2.0
            rows += [e_p + period * (m + 1) * e_v, -e_p - period * (m + 1) * e_v]
            rhs += [hi + slack, -lo + slack]
    for r in _VEL_ROWS:
        rows.append(np.concatenate([np.zeros(2), r]))
        rhs.append(v_max)
    return minimal(np.array(rows), np.array(rhs))


def pre_set(omega: HPoly, *, period: float, dv_max: float) -> HPoly:
    """Exact ``Pre(Ω) = {x : ∃u, |u|∞ <= dv_max, A x + B u ∈ Ω}`` (4-D, minimal H-rep).

    With ``w = v + u`` the set is the projection onto ``(p, v)`` of the 6-D polytope
    ``{(p, v, w) : H_p (p + T v) + H_v w <= h, |w - v|∞ <= dv_max}``; ``w`` is eliminated by
    Fourier–Motzkin, one coordinate at a time, with LP redundancy removal after each step.
    """
    H, h = omega
    Hp, Hv = H[:, :2], H[:, 2:]
    # columns: p (2), v (2), w (2)
    A6 = np.hstack([Hp, period * Hp, Hv])
    eye = np.eye(2)
    box = np.vstack([np.hstack([np.zeros((2, 2)), -eye, eye]), np.hstack([np.zeros((2, 2)), eye, -eye])])
    A6 = np.vstack([A6, box])
    b6 = np.concatenate([h, np.full(4, dv_max)])
    A, b = A6, b6
    for _ in range(2):
        A, b = _fm_eliminate_last(A, b)
        A, b = minimal(A, b)
    return A, b


def _fm_eliminate_last(A: np.ndarray, b: np.ndarray) -> HPoly:
    """Fourier–Motzkin: project ``{A x <= b}`` along its last coordinate (exact, possibly redundant)."""
    c = A[:, -1]
    pos, neg, zero = c > 1e-12, c < -1e-12, np.abs(c) <= 1e-12
    rows = [A[zero, :-1]]
    rhs = [b[zero]]
    Ap, bp = A[pos] / c[pos, None], b[pos] / c[pos]
    An, bn = A[neg] / -c[neg, None], b[neg] / -c[neg]
    if len(Ap) and len(An):
        rows.append((Ap[:, None, :-1] + An[None, :, :-1]).reshape(-1, A.shape[1] - 1))
        rhs.append((bp[:, None] + bn[None, :]).reshape(-1))
    return np.vstack(rows), np.concatenate(rhs)


def invariant_fixed_point(K: HPoly, *, period: float, v_max: float, dv_max: float,
                          max_iterations: int = 200) -> tuple[HPoly, int]:
    """Maximal control invariant set in ``K × V`` by the pre-set iteration; returns ``(C, iterations)``.

    Convergence: stop at the first ``k`` with ``Ω_{k+1} ⊇ Ω_k`` (LPs, tolerance 1e-8 m); then ``Ω_k`` is
    returned (minimal H-rep).

    Raises:
        ValueError: the iteration did not converge within ``max_iterations`` or the set became empty.
    """
    omega = minimal(*state_set(K, v_max))
    for k in range(1, max_iterations + 1):
        pre = pre_set(omega, period=period, dv_max=dv_max)
        nxt = minimal(np.vstack([pre[0], omega[0]]), np.concatenate([pre[1], omega[1]]))
        if contains_poly(nxt, omega, tol=1e-8 + LP_TOL):
            return omega, k
        omega = nxt
    raise ValueError(f"control invariant set iteration did not converge in {max_iterations} iterations")


def maximal_invariant(K: HPoly, *, period: float, v_max: float, dv_max: float) -> tuple[HPoly, str]:
    """``C`` for the position set ``K``: closed form for rectangles, fixed point otherwise.

    Returns ``(C, method)`` with ``method`` ``"closed-form box"`` or ``"fixed point (k iterations)"``.
    """
    box = axis_box(K)
    if box is not None:
        return invariant_box(box, period=period, v_max=v_max, dv_max=dv_max), "closed-form box"
    C, k = invariant_fixed_point(K, period=period, v_max=v_max, dv_max=dv_max)
    return C, f"fixed point ({k} iterations)"
