"""Reference formulation of the transition QP in CVXPY (states kept as variables, not condensed).

Used as the independent check of :class:`~hiercon_mj.mpc.transition.TransitionMpc` in the tests and as
the baseline of ``hiercon bench mpc``. One CVXPY problem per window ``n`` is built once (DPP, so it is
compiled once); per call only its parameters change: ``x0``, the target ``x_f``, the tube's and ``C_cj``'s
H-representations (padded with ``0 <= 1`` rows to fixed sizes). CVXPY is a test extra: import this module
only where CVXPY is installed.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import cvxpy as cp
import numpy as np

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.mpc.config import MpcConfig
from hiercon_mj.sets.dynamics import double_integrator

if TYPE_CHECKING:
    from hiercon_mj.planning.workspace import Workspace
    from hiercon_mj.sets.workspace_sets import WorkspaceSets

_VEL = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])


class CvxpyTransitionQp:
    """The QP (A-1, A-2) in CVXPY with the same constraint semantics as ``TransitionMpc``.

    Args:
        workspace, sets, config: as for ``TransitionMpc``.
        solver: CVXPY solver name (``"OSQP"`` for the benchmark, ``"CLARABEL"`` for accurate checks).
        solver_options: passed to ``Problem.solve``.
    """

    def __init__(self, workspace: Workspace, sets: WorkspaceSets, config: MpcConfig, *, solver: str = "OSQP",
                 solver_options: dict | None = None) -> None:
        self.workspace, self.sets, self.config = workspace, sets, config
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        self.N = config.horizon
        self._m_tube = max(len(sets.eroded_hrep(c)[0]) for c in workspace.names)
        for a, b in sets.transitions:
            try:
                self._m_tube = max(self._m_tube, len(sets.tube_hrep(a, b)[0]))
            except WorkspaceError:  # no tube (diagonal neighbours)
                continue
        self._m_c = max(len(sets.invariant_hrep(c)[0]) for c in workspace.names)
        self._problems: dict[int, tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable, cp.Variable]] = {}

    def _problem(self, n: int) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable, cp.Variable]:
        if n in self._problems:
            return self._problems[n]
        cfg, N = self.config, self.N
        A, B = double_integrator(cfg.period)
        x = cp.Variable((N + 1, 4))
        u = cp.Variable((N, 2))
        par = {
            "x0": cp.Parameter(4), "xf": cp.Parameter(4),
            "At": cp.Parameter((self._m_tube, 2)), "bt": cp.Parameter(self._m_tube),
            "Ac": cp.Parameter((self._m_c, 4)), "bc": cp.Parameter(self._m_c),
        }
        # sum_squares of sqrt-weighted residuals (quad_form with a parameter inside is not DPP)
        sQ, sQf, sR = (np.diag(np.sqrt(w)) for w in (cfg.q, cfg.qf, cfg.r))
        cost = 0
        cons = [x[0] == par["x0"], cp.abs(u) <= cfg.dv_max]
        for k in range(N):
            cons.append(x[k + 1] == A @ x[k] + B @ u[k])
            cost += cp.sum_squares(sQ @ (x[k] - par["xf"])) + cp.sum_squares(sR @ u[k])
        cost += cp.sum_squares(sQf @ (x[N] - par["xf"]))
        for k in range(1, N + 1):
            cons.append(_VEL @ x[k, 2:] <= cfg.v_max)
            if k >= N - n:
                cons.append(par["Ac"] @ x[k] <= par["bc"])
            else:
                cons.append(par["At"] @ x[k, :2] <= par["bt"])
        prob = cp.Problem(cp.Minimize(cost), cons)
        self._problems[n] = (prob, par, x, u)
        return self._problems[n]

    def solve(self, state: np.ndarray, transition: tuple[str, str], n: int) -> tuple[bool, float, np.ndarray,
                                                                                      np.ndarray, float]:
        """``(success, cost, states (N+1, 4), inputs (N, 2), solve_time_s)`` of the same QP."""
        t0 = time.perf_counter()
        ci, cj = transition
        prob, par, x, u = self._problem(n)
        At, bt = self.sets.tube_hrep(ci, cj)
        Ac, bc = self.sets.invariant_hrep(cj)
        par["x0"].value = np.asarray(state, dtype=float)
        par["xf"].value = self.sets.target(cj)
        par["At"].value = _pad(At, self._m_tube)
        par["bt"].value = _pad_b(bt, self._m_tube)
        par["Ac"].value = _pad(Ac, self._m_c)
        par["bc"].value = _pad_b(bc, self._m_c)
        try:
            prob.solve(solver=self.solver, warm_start=True, **self.solver_options)
        except cp.error.SolverError:
            return False, float("nan"), np.full((self.N + 1, 4), np.nan), np.full((self.N, 2), np.nan), \
                time.perf_counter() - t0
        ok = prob.status in ("optimal", "optimal_inaccurate")
        if not ok:
            return False, float("nan"), np.full((self.N + 1, 4), np.nan), np.full((self.N, 2), np.nan), \
                time.perf_counter() - t0
        return True, float(prob.value), np.asarray(x.value), np.asarray(u.value), time.perf_counter() - t0


def _pad(A: np.ndarray, m: int) -> np.ndarray:
    return np.vstack([A, np.zeros((m - len(A), A.shape[1]))])


def _pad_b(b: np.ndarray, m: int) -> np.ndarray:
    return np.concatenate([b, np.ones(m - len(b))])
