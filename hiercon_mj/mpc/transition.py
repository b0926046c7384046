"""The transition MPC of thesis appendix A as a condensed QP solved by a CasADi conic solver.

Problem (A-1, A-2), for a transition ``ci → cj`` at window ``n`` (steps since the command arrived)::

    min_U  Σ_{k<N} ‖x[k] - x_f‖²_Q + ‖u[k]‖²_R + ‖x[N] - x_f‖²_Qf
    s.t.   x[k+1] = A x[k] + B u[k],  x[0] = measured state
           pos(x[k]) ∈ (ci ∪ cj) ⊖ B_δ,  |vx|+|vy| <= v_max       k = 0 .. N-1-n
           x[k] ∈ C_cj  (the full 4-D invariant set)              k = N-n .. N
           |vx[k]| + |vy[k]| <= v_max                             k = 0 .. N
           |u[k]|∞ <= dv_max                                       k = 0 .. N-1

with ``x_f`` = centre of ``C_cj`` and zero velocity. States are eliminated (``x[k] = Φ_k x0 + Γ_k U``),
leaving ``2N`` variables (30 for N = 15): the Hessian is constant; only the linear term, the constraint
matrix (cached per transition and window) and its bounds change per call. The row count depends only on
the window ``n`` (blocks padded with ``0 <= 1`` rows to the workspace's largest tube and ``C_p``), so the
CasADi solver for each ``n`` is built once per MPC object (i.e. per T, N, weights, bounds) and called
through CasADi's function-buffer interface: inputs are bound NumPy arrays, no per-call conversion.
Warm start: the previous solution shifted by one step (primal and bound multipliers) is passed as
``x0``/``lam_x0`` (OSQP is configured to warm-start from it; whether the qpOASES and DAQP plugins use
it is up to CasADi's interface). The default DAQP, a dual active-set method that is exact at its
solution, takes ~0.1 ms per call here (``hiercon bench mpc``); on the same recorded calls CasADi's
OSQP (tolerances below, warm-started) took 3.6× and qpOASES 1.2× DAQP's median time (one run on the
shared 2-core machine).

The constraints on ``x[0]`` are data and are checked before solving; at ``n = 0`` the start must also be
in ``C_ci`` (the thesis's assumption that makes the transition feasible) unless
``MpcConfig.require_start_in_invariant`` is off. Every returned solution is re-checked against all
constraints (tolerance ``MpcConfig.constraint_tol``); a solver answer that fails the check is a failed
result, never a success.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.mpc.config import MpcConfig
from hiercon_mj.sets.dynamics import prediction_matrices
from hiercon_mj.sets.invariant import state_set

if TYPE_CHECKING:
    from hiercon_mj.planning.workspace import Workspace
    from hiercon_mj.sets.workspace_sets import WorkspaceSets


@dataclasses.dataclass(frozen=True)
class MpcResult:
    """One MPC solve.

    Attributes:
        success: a solution satisfying every constraint (within ``constraint_tol``) was found.
        states: ``(N+1, 4)`` predicted ``x[0..N]`` = (px, py, vx, vy) [m, m/s] (NaN when failed).
        inputs: ``(N, 2)`` ``u[0..N-1]`` [m/s per step] (NaN when failed).
        cost: optimal value of (A-1) (NaN when failed).
        solve_time_s: wall time [s] of the whole ``step`` call (checks + solve).
        reason: empty on success, else why it failed (names the cells).
        transition: ``(ci, cj)``.
        n: the window.
        max_violation: largest constraint violation of the returned solution (NaN when none).
        solver_status: the solver's return status.
    """

    success: bool
    states: np.ndarray
    inputs: np.ndarray
    cost: float
    solve_time_s: float
    reason: str
    transition: tuple[str, str]
    n: int
    max_violation: float = float("nan")
    solver_status: str = ""

    @property
    def first_input(self) -> np.ndarray:
        """``(2,)`` ``u[0]`` to apply."""
        return self.inputs[0]


@dataclasses.dataclass
class _Rows:
    """Constraint data of one (transition, n): ``G U <= h - F x0`` (``G`` also as a CasADi DM)."""

    G: np.ndarray  # (m_n, 2N)
    G_flat: np.ndarray  # G in CasADi's column-major order (bound to the solver buffer per call)
    h: np.ndarray  # (m_n,)
    F: np.ndarray  # (m_n, 4)


class TransitionMpc:
    """The middle layer's transition MPC for one workspace (solver built once here).

    Args:
        workspace: the partition.
        sets: its :class:`~hiercon_mj.sets.WorkspaceSets` (for the same T, N, v_max, dv_max, δ).
        config: the MPC parameters.
        row_cache: a dict to keep the constraint rows per (transition, window) in, shared by MPC objects of
            the same ``workspace``, ``sets`` and ``config`` (one per robot, or one per run of a benchmark or a
            sweep: the rows are pure data, built once instead of once per object); default: this object's own.

    Raises:
        ValueError: ``sets`` were computed for different set parameters, or an unknown solver.
    """

    def __init__(self, workspace: Workspace, sets: WorkspaceSets, config: MpcConfig, *,
                 row_cache: dict[tuple[str, str, int], _Rows] | None = None) -> None:
        sc = sets.config
        for name in ("period", "horizon", "v_max", "dv_max", "delta"):
            if getattr(sc, name) != getattr(config, name):
                raise ValueError(f"`sets` were computed with {name}={getattr(sc, name)!r} but the MPC config "
                                 f"has {name}={getattr(config, name)!r}")
        if not ca.has_conic(config.solver):
            raise ValueError(f"`solver` {config.solver!r} is not a CasADi conic plugin here")
        self.workspace = workspace
        self.sets = sets
        self.config = config
        N = config.horizon
        self.N = N
        self._Phi, self._Gamma = prediction_matrices(config.period, N)
        Q, Qf, R = np.diag(config.q), np.diag(config.qf), np.diag(config.r)
        self._Qk = [Q] * N + [Qf]
        H = np.kron(np.eye(N), R)
        for k in range(1, N + 1):
            H += self._Gamma[k].T @ self._Qk[k] @ self._Gamma[k]
        self._H = 2.0 * H
        # fixed row layout per step: [tube + velocity rows (padded)] + [C_cj rows (padded)]
        tubes = [self._tube_or_none(a, b) for a, b in sets.transitions]
        tube_sizes = [len(t[0]) for t in tubes if t is not None]
        self._m_tube = max(tube_sizes, default=0) + 4
        self._m_target = max(len(sets.invariant_hrep(c)[0]) for c in workspace.names)
        self._solvers: dict[int, _Solver] = {}
        self._rows: dict[tuple[str, str, int], _Rows] = {} if row_cache is None else row_cache
        self._warm: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        # g = Mx x0 - Mf xf,  cost = 1/2 U'HU + g'U + x0'Cxx x0 - 2 x0'Cxf xf + xf'Cff xf
        Phi_s = self._Phi.reshape(-1, 4)
        Gam_s = self._Gamma.reshape(-1, 2 * N)
        Qb = np.zeros((4 * (N + 1), 4 * (N + 1)))
        for k in range(N + 1):
            Qb[4 * k : 4 * k + 4, 4 * k : 4 * k + 4] = self._Qk[k]
        S = np.tile(np.eye(4), (N + 1, 1))
        self._Mx = 2.0 * Gam_s.T @ Qb @ Phi_s
        self._Mf = 2.0 * Gam_s.T @ Qb @ S
        self._Cxx = Phi_s.T @ Qb @ Phi_s
        self._Cxf = Phi_s.T @ Qb @ S
        self._Cff = S.T @ Qb @ S
        self._Phi_s, self._Gam_s = Phi_s, Gam_s
        self._targets: dict[str, np.ndarray] = {}
        self._start_sets: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}

    def _solver(self, n: int) -> _Solver:
        """The QP solver for window ``n`` (built once; its row count depends only on ``n``)."""
        if n not in self._solvers:
            N = self.N
            m = (N - 1 - n) * self._m_tube + (n + 1) * self._m_target if n < N else N * self._m_target
            fn = ca.conic(f"transition_mpc_n{n}", self.config.solver,
                          {"h": ca.Sparsity.dense(2 * N, 2 * N), "a": ca.Sparsity.dense(m, 2 * N)},
                          _solver_options(self.config))
            self._solvers[n] = _Solver(fn, self._H, self.config.dv_max, m)
        return self._solvers[n]

    def _tube_or_none(self, ci: str, cj: str) -> tuple[np.ndarray, np.ndarray] | None:
        try:
            return self.sets.tube_hrep(ci, cj)
        except WorkspaceError:
            return None

    # -- constraint data --------------------------------------------------------------------------
    def _transition_rows(self, ci: str, cj: str, n: int) -> _Rows:
        """Rows at window ``n``: tube × V for k = 1..N-1-n, C_cj (which includes V) for k = N-n..N.

        Blocks are padded with ``0 <= 1`` rows so the row count depends on ``n`` only.
        """
        key = (ci, cj, n)
        cached = self._rows.get(key)
        if cached is not None:
            return cached
        N = self.N
        Ax, bx = state_set(self.sets.tube_hrep(ci, cj), self.config.v_max)
        Ac, bc = self.sets.invariant_hrep(cj)
        G, h, F = [], [], []
        for k in range(1, N + 1):
            A, b, m = (Ac, bc, self._m_target) if k >= N - n else (Ax, bx, self._m_tube)
            pad = m - len(A)
            G.append(np.vstack([A @ self._Gamma[k], np.zeros((pad, 2 * N))]))
            F.append(np.vstack([A @ self._Phi[k], np.zeros((pad, 4))]))
            h.append(np.concatenate([b, np.ones(pad)]))
        Gm = np.vstack(G)
        rows = _Rows(Gm, np.ascontiguousarray(Gm.ravel(order="F")), np.concatenate(h), np.vstack(F))
        self._rows[key] = rows
        return rows

    def _target(self, cell: str) -> np.ndarray:
        if cell not in self._targets:
            self._targets[cell] = self.sets.target(cell)
        return self._targets[cell]

    # -- the step ---------------------------------------------------------------------------------
    def step(self, state: np.ndarray, transition: tuple[str, str], n: int) -> MpcResult:
        """Solve the transition QP from ``state`` (4,) for ``transition = (ci, cj)`` at window ``n``.

        Returns a failed :class:`MpcResult` (never raises) for: an unknown or non-adjacent pair, a union
        that is not convex, ``n > N``, a start state violating the constraints on ``x[0]`` (or outside
        ``C_ci`` at ``n = 0``), an infeasible QP, or a solver answer violating the constraints. A pair
        that the reachability check removed is still attempted (it may be feasible from this state).
        Not thread-safe: one object per robot / thread (the solver buffers are reused).

        Raises:
            ValueError: ``state`` is not 4 finite numbers, or ``n`` is negative (caller bugs).
        """
        t0 = time.perf_counter()
        x0 = np.asarray(state, dtype=float).reshape(-1)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"`state` must be 4 finite numbers (px, py, vx, vy), got {state!r}")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"`n` must be a non-negative integer, got {n!r}")
        n = int(n)
        ci, cj = transition
        cfg, N = self.config, self.N
        tol = cfg.constraint_tol

        def fail(reason: str, status: str = "") -> MpcResult:
            return MpcResult(False, np.full((N + 1, 4), np.nan), np.full((N, 2), np.nan), float("nan"),
                             time.perf_counter() - t0, reason, (ci, cj), n, solver_status=status)

        if ci not in self.workspace or cj not in self.workspace:
            unknown = ci if ci not in self.workspace else cj
            return fail(f"transition {ci} → {cj}: unknown cell {unknown!r}")
        tube = self._tube_or_none(ci, cj)
        if tube is None:
            return fail(f"transition {ci} → {cj} is not possible: {self.sets.reason(ci, cj)}")
        if n > N:
            return fail(f"transition {ci} → {cj}: n = {n} > N = {N}, the transition should have completed")
        if (ci, cj) not in self._start_sets:
            self._start_sets[(ci, cj)] = state_set(tube, cfg.v_max)
        A0, b0 = self.sets.invariant_hrep(cj) if n >= N else self._start_sets[(ci, cj)]
        viol0 = float(np.max(A0 @ x0 - b0))
        if viol0 > tol:
            where = f"C_{cj}" if n >= N else f"({ci} ∪ {cj}) ⊖ B_δ × V"
            return fail(f"transition {ci} → {cj}: start state {_fmt(x0)} is outside {where} "
                        f"(violation {viol0:.3g})")
        if n == 0 and cfg.require_start_in_invariant:
            Ai, bi = self.sets.invariant_hrep(ci)
            vi = float(np.max(Ai @ x0 - bi))
            if vi > tol:
                return fail(f"transition {ci} → {cj}: start state {_fmt(x0)} is outside C_{ci} "
                            f"(violation {vi:.3g})")

        rows = self._transition_rows(ci, cj, n)
        uba = rows.h - rows.F @ x0
        xf = self._target(cj)
        g = self._Mx @ x0 - self._Mf @ xf
        solver = self._solver(n)
        warm = self._warm.get((ci, cj))
        ok, status = solver.solve(g, rows, uba, warm)
        U = solver.x.copy()
        if not ok or not np.all(np.isfinite(U)):
            self._warm.pop((ci, cj), None)
            note = "" if self.sets.feasible(ci, cj) else f" (the transition was removed: {self.sets.reason(ci, cj)})"
            return fail(f"transition {ci} → {cj} at n = {n}: QP infeasible or unsolved ({status}): no input "
                        f"sequence reaches C_{cj} within {N - n} steps inside ({ci} ∪ {cj}) ⊖ B_δ{note}", status)
        # warm start for the next call: the solution shifted by one step (primal and bound multipliers)
        lam_x = solver.lam_x
        self._warm[(ci, cj)] = (np.concatenate([U[2:], np.zeros(2)]), np.concatenate([lam_x[2:], np.zeros(2)]))
        viol = max(float(np.max(rows.G @ U - uba)), float(np.max(np.abs(U)) - cfg.dv_max), viol0)
        if viol > tol:
            return fail(f"transition {ci} → {cj} at n = {n}: solver answer violates the constraints by "
                        f"{viol:.3g} > {tol:g}", status)
        X = (self._Phi_s @ x0 + self._Gam_s @ U).reshape(N + 1, 4)
        cost = float(0.5 * U @ self._H @ U + g @ U + x0 @ self._Cxx @ x0 - 2.0 * x0 @ self._Cxf @ xf
                     + xf @ self._Cff @ xf)
        return MpcResult(True, X, U.reshape(N, 2), cost, time.perf_counter() - t0, "", (ci, cj), n,
                         max_violation=viol, solver_status=status)

    def reset_warm_start(self) -> None:
        """Forget all warm starts (e.g. after a replan)."""
        self._warm.clear()


class _Solver:
    """A CasADi conic function called through its buffer interface (no per-call conversions).

    Inputs are bound once to NumPy arrays owned here, which each call overwrites in place; only the
    constraint matrix is re-bound per call (it is cached per transition and window).
    """

    def __init__(self, fn: ca.Function, H: np.ndarray, dv_max: float, m: int) -> None:
        self.fn = fn
        nu = H.shape[0]
        self._buf, self._eval = fn.buffer()
        names_in = fn.name_in()
        self._ia = names_in.index("a")
        self._in = {
            "h": np.ascontiguousarray(H.ravel(order="F")),
            "g": np.zeros(nu),
            "lba": np.full(m, -np.inf),
            "uba": np.zeros(m),
            "lbx": np.full(nu, -dv_max),
            "ubx": np.full(nu, dv_max),
            "x0": np.zeros(nu),
            "lam_x0": np.zeros(nu),
            "lam_a0": np.zeros(m),
        }
        for name, arr in self._in.items():
            self._buf.set_arg(names_in.index(name), memoryview(arr))
        self.x = np.zeros(nu)
        self.lam_x = np.zeros(nu)
        self._cost = np.zeros(1)
        self._lam_a = np.zeros(m)
        for name, arr in (("x", self.x), ("cost", self._cost), ("lam_a", self._lam_a), ("lam_x", self.lam_x)):
            self._buf.set_res(fn.name_out().index(name), memoryview(arr))

    def solve(self, g: np.ndarray, rows: _Rows, uba: np.ndarray,
              warm: tuple[np.ndarray, np.ndarray] | None) -> tuple[bool, str]:
        """Solve; returns ``(success, status)``; the solution is in ``self.x``."""
        self._in["g"][:] = g
        self._in["uba"][:] = uba
        if warm is None:
            self._in["x0"][:] = 0.0
            self._in["lam_x0"][:] = 0.0
        else:
            self._in["x0"][:] = warm[0]
            self._in["lam_x0"][:] = warm[1]
        self._buf.set_arg(self._ia, memoryview(rows.G_flat))
        self._eval()
        stats = self._buf.stats()
        return bool(stats.get("success", False)), str(stats.get("return_status", ""))


def _fmt(x: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in x) + ")"


def _solver_options(config: MpcConfig) -> dict:
    """Plugin options: tight tolerances (the answer is re-checked), no printing."""
    opts: dict = {"error_on_fail": False}
    if config.solver == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "polish": True,
                        "max_iter": 20000}
        opts["warm_start_primal"] = True
        opts["warm_start_dual"] = True
    elif config.solver == "qpoases":
        opts["printLevel"] = "none"
        opts["sparse"] = False
    elif config.solver == "daqp":
        pass
    elif config.solver == "proxqp":
        opts["proxqp"] = {"eps_abs": 1e-9}
    return opts
