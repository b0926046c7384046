"""N-step reachability of the transition MPC's constraint set, checked exactly by LPs.

For a transition ``p_i → p_j`` the MPC (thesis appendix A, window ``n``) admits the input sequence
``U = (u[0..N-1])`` from ``x[0]`` iff

* ``x[k]`` has position in the tube ``(p_i ∪ p_j) ⊖ B_δ`` and velocity in ``V`` for ``k = 0 .. N-1-n``,
* ``x[k] ∈ C_pj`` (the full 4-D invariant set) for ``k = N-n .. N``,
* ``|vx| + |vy| <= v_max`` for ``k = 0 .. N`` and ``|u[k]|∞ <= dv_max``.

With ``x[k] = Φ_k x[0] + Γ_k U`` these are linear inequalities ``G U <= h - F x[0]`` (built by
:func:`transition_constraints`). The set ``R_N(C_pj)`` of starts with a feasible ``U`` (window ``n = 0``)
is the projection of a polytope, hence convex, so ``C_pi ⊆ R_N(C_pj)`` holds iff every vertex of ``C_pi``
is in it: one feasibility LP per vertex (:func:`check_inclusion`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linprog

from hiercon_mj.sets.dynamics import prediction_matrices
from hiercon_mj.sets.hpoly import HPoly, vertices
from hiercon_mj.sets.invariant import state_set


def transition_constraints(tube: HPoly, target: HPoly, *, period: float, horizon: int, v_max: float,
                           n: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(G (m, 2N), h (m,), F (m, 4))`` with the MPC's constraints on ``x[1..N]`` as ``G U <= h - F x0``.

    ``tube`` is the 2-D position polytope, ``target`` the 4-D ``C_pj``; ``n`` in ``0 .. N``. The
    constraints on ``x[0]`` itself are not included (``x[0]`` is data; see :func:`start_violation`).

    Raises:
        ValueError: ``n`` outside ``0 .. horizon``.
    """
    N = horizon
    if not 0 <= n <= N:
        raise ValueError(f"`n` must be in 0..{N}, got {n!r}")
    Phi, Gamma = prediction_matrices(period, N)
    Ax, bx = state_set(tube, v_max)
    At, bt = target
    G, h, F = [], [], []
    for k in range(1, N + 1):
        A, b = (At, bt) if k >= N - n else (Ax, bx)
        G.append(A @ Gamma[k])
        F.append(A @ Phi[k])
        h.append(b)
    return np.vstack(G), np.concatenate(h), np.vstack(F)


def start_violation(x0: np.ndarray, tube: HPoly, target: HPoly, *, horizon: int, v_max: float,
                    n: int) -> float:
    """Largest violation [m or m/s] of the constraints the MPC puts on ``x[0]`` (<= 0 when satisfied)."""
    A, b = target if n >= horizon else state_set(tube, v_max)
    return float(np.max(A @ np.asarray(x0, dtype=float) - b))


@dataclasses.dataclass(frozen=True)
class InclusionResult:
    """Outcome of ``C_pi ⊆ R_N(C_pj)``: ``ok``; the first failing vertex ``(4,)`` or ``None``; counts."""

    ok: bool
    failing_vertex: np.ndarray | None
    vertices_checked: int
    num_vertices: int


def check_inclusion(source: HPoly, tube: HPoly, target: HPoly, *, period: float, horizon: int,
                    v_max: float, dv_max: float) -> InclusionResult:
    """Exact test of ``source ⊆ R_N(target)`` with the path constraint ``tube``: one LP per vertex.

    Stops at the first vertex from which no admissible input sequence exists.
    """
    G, h, F = transition_constraints(tube, target, period=period, horizon=horizon, v_max=v_max, n=0)
    verts = vertices(*source)
    bounds = [(-dv_max, dv_max)] * (2 * horizon)
    zero = np.zeros(2 * horizon)
    for i, x0 in enumerate(verts):
        res = linprog(zero, A_ub=G, b_ub=h - F @ x0, bounds=bounds, method="highs")
        if res.status != 0:
            return InclusionResult(False, x0, i + 1, len(verts))
    return InclusionResult(True, None, len(verts), len(verts))
