"""``hiercon bench mpc``: transition-MPC solve time along the thesis's ch. 7 lap, ours vs CVXPY.

The workload is real: the 4 × 5 grid of 0.25 m cells, the ch. 7 run (prefix c31 c21 c11 c12, then the
suffix cycle repeated) flown in closed loop with our MPC from (0.2, 0.6, 0, 0): each period ``u[0]`` is
applied to the double integrator and a transition ends when the state enters ``C_cj``. Every call
``(state, transition, n)`` of that loop is recorded; then both solvers are timed on the same list:

* ours: :class:`~hiercon_mj.mpc.TransitionMpc` (condensed 30-variable QP, CasADi + DAQP through the
  function-buffer interface; the time is the whole ``step`` call, checks included);
* baseline: :class:`~hiercon_mj.mpc.reference.CvxpyTransitionQp` with OSQP (one DPP problem per window
  ``n``, compiled once, parameters updated; the time is ``Problem.solve``).

Also reported: agreement of the optimal costs, and the set precomputation time for the grid (cold, no
cache) and the cache load time.
"""

from __future__ import annotations

import itertools
import tempfile
import time

import numpy as np

from hiercon_mj.bench import BenchResult, median, p95
from hiercon_mj.mpc import MpcConfig, TransitionMpc
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sets import compute_sets

#: Thesis ch. 7 accepting run (cells).
PREFIX = ["c31", "c21", "c11", "c12"]
SUFFIX = ["c13", "c14", "c24", "c34", "c44", "c45", "c35", "c34", "c24", "c14", "c13", "c12", "c11", "c12"]


def record_calls(mpc: TransitionMpc, cells: list[str], x0: np.ndarray) -> list[tuple[np.ndarray, tuple[str, str], int]]:
    """Closed loop along ``cells``: the list of ``(state, transition, n)`` calls our MPC received.

    Raises:
        RuntimeError: a solve failed (names the transition), which would make the workload meaningless.
    """
    calls = []
    x = np.asarray(x0, dtype=float)
    for ci, cj in itertools.pairwise(cells):
        A, b = mpc.sets.invariant_hrep(cj)
        for n in range(mpc.N + 1):
            r = mpc.step(x, (ci, cj), n)
            if not r.success:
                raise RuntimeError(f"benchmark workload failed: {r.reason}")
            calls.append((x.copy(), (ci, cj), n))
            x = r.states[1]
            if np.all(A @ x <= b + mpc.config.constraint_tol):
                break
    return calls


def run(*, quick: bool = False) -> BenchResult:
    """Run the benchmark (``quick``: one lap and fewer repetitions)."""
    from hiercon_mj.mpc.reference import CvxpyTransitionQp

    ws = grid_workspace(4, 5, labels={"c11": "b", "c45": "g"})
    cfg = MpcConfig()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        sets = compute_sets(ws, cfg, cache_dir=tmp)
        t_sets = time.perf_counter() - t0
        t0 = time.perf_counter()
        cached = compute_sets(ws, cfg, cache_dir=tmp)
        t_load = time.perf_counter() - t0
        if not cached.from_cache:
            raise RuntimeError("the set cache was not used on the second call")
    mpc = TransitionMpc(ws, sets, cfg)
    laps = 1 if quick else 4
    cells = PREFIX + SUFFIX * laps
    calls = record_calls(mpc, cells, np.array([0.2, 0.6, 0.0, 0.0]))
    repeat = 1 if quick else 3
    ours, costs = [], []
    for _ in range(repeat):
        mpc.reset_warm_start()
        for x, tr, n in calls:
            t = time.perf_counter()
            r = mpc.step(x, tr, n)
            ours.append((time.perf_counter() - t) * 1e3)
            costs.append(r.cost)
    ref = CvxpyTransitionQp(ws, sets, cfg, solver="OSQP")
    base, ref_costs = [], []
    sub = calls if not quick else calls[:40]
    for x, tr, n in sub:  # first pass compiles the per-n problems; time the second pass
        ref.solve(x, tr, n)
    for x, tr, n in sub:
        t = time.perf_counter()
        ok, c, *_ = ref.solve(x, tr, n)
        base.append((time.perf_counter() - t) * 1e3)
        ref_costs.append(c if ok else np.nan)
    ours_costs = np.array(costs[: len(calls)])[: len(sub)]
    rel = np.abs(ours_costs - np.array(ref_costs)) / np.maximum(1e-9, np.abs(ref_costs))
    rows = [
        {"what": "ours: TransitionMpc.step (CasADi conic, " + cfg.solver + ")", "calls": len(ours),
         "median_ms": median(ours), "p95_ms": p95(ours), "max_ms": max(ours)},
        {"what": "baseline: CVXPY + OSQP (DPP, compiled once)", "calls": len(base), "median_ms": median(base),
         "p95_ms": p95(base), "max_ms": max(base)},
        {"what": "cost agreement |ours - cvxpy| / cvxpy (OSQP default tolerances)", "max": float(np.nanmax(rel)),
         "median": float(np.nanmedian(rel))},
        {"what": "set precomputation, 4x5 grid, cold", "seconds": t_sets,
         "transitions": len(sets.transitions), "removed": len(sets.removed)},
        {"what": "set cache load, 4x5 grid", "seconds": t_load},
    ]
    return BenchResult(
        name="mpc", median_ms=median(ours), baseline_median_ms=median(base), rows=rows,
        baseline="CVXPY+OSQP, same QP, parameters updated",
        extra={"p95_ms": p95(ours), "baseline_p95_ms": p95(base), "calls": len(calls), "laps": laps,
               "sets_precompute_s": t_sets, "sets_cache_load_s": t_load},
    )
