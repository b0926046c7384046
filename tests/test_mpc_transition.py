"""Transition MPC: constraint satisfaction, agreement with CVXPY, closed loops, failure results."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from hiercon_mj.mpc import MpcConfig, MpcResult, TransitionMpc
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sets import compute_sets
from hiercon_mj.sets.dynamics import double_integrator
from hiercon_mj.sets.hpoly import vertices
from hiercon_mj.sets.invariant import state_set

#: Constraint tolerance of the checks [m, m/s] (= MpcConfig.constraint_tol).
TOL = 1e-6
#: Cost agreement with CVXPY + Clarabel (relative), and input agreement [m/s per step].
COST_RTOL, U_ATOL = 1e-6, 1e-4

LAP = ["c31", "c21", "c11", "c12", "c13", "c14", "c24", "c34", "c44", "c45", "c35", "c34", "c24", "c14",
       "c13", "c12", "c11", "c12"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    ws = grid_workspace(4, 5, labels={"c11": "b", "c45": "g"})
    cfg = MpcConfig()
    sets = compute_sets(ws, cfg, cache_dir=tmp_path_factory.getbasetemp() / "hiercon_sets_cache")
    return ws, cfg, sets, TransitionMpc(ws, sets, cfg)


def assert_satisfies_constraints(sets, cfg: MpcConfig, r: MpcResult, x0: np.ndarray) -> None:
    """Every constraint of (A-2) within TOL, and x[N-n] ∈ C_cj (reached within N - n steps)."""
    assert r.success, r.reason
    N, n = cfg.horizon, r.n
    ci, cj = r.transition
    X, U = r.states, r.inputs
    assert X.shape == (N + 1, 4) and U.shape == (N, 2)
    A, B = double_integrator(cfg.period)
    assert np.allclose(X[0], x0, atol=1e-12)
    assert np.allclose(X[1:], X[:-1] @ A.T + U @ B.T, atol=1e-9)
    assert np.max(np.abs(U)) <= cfg.dv_max + TOL
    assert np.max(np.abs(X[:, 2]) + np.abs(X[:, 3])) <= cfg.v_max + TOL
    Ax, bx = state_set(sets.tube_hrep(ci, cj), cfg.v_max)
    Ac, bc = sets.invariant_hrep(cj)
    for k in range(N + 1):
        if k <= N - 1 - n:
            assert np.max(Ax @ X[k] - bx) <= TOL, f"x[{k}] leaves the tube"
        else:
            assert np.max(Ac @ X[k] - bc) <= TOL, f"x[{k}] not in C_{cj}"
    assert np.max(Ac @ X[N - n] - bc) <= TOL


def _sample(sets, cell, rng, k=1):
    V = vertices(*sets.invariant_hrep(cell))
    return rng.dirichlet(np.full(len(V), 0.2), size=k) @ V


@pytest.mark.slow
def test_random_instances_match_cvxpy(setup):
    """Same feasibility and the same optimum as CVXPY + Clarabel on random (start, transition, n)."""
    from hiercon_mj.mpc.reference import CvxpyTransitionQp

    ws, cfg, sets, mpc = setup
    ref = CvxpyTransitionQp(ws, sets, cfg, solver="CLARABEL")
    rng = np.random.default_rng(7)
    pairs = [(a, b) for (a, b), t in sets.transitions.items() if t.feasible]
    n_feasible = n_infeasible = 0
    for _ in range(40):
        ci, cj = pairs[rng.integers(len(pairs))]
        n = int(rng.choice([0, 0, 3, 9, 13, 14]))
        x0 = _sample(sets, ci, rng)[0]
        r = mpc.step(x0, (ci, cj), n)
        ok, cost, _, u, _ = ref.solve(x0, (ci, cj), n)
        assert r.success == ok, (ci, cj, n, r.reason)
        if ok:
            n_feasible += 1
            assert_satisfies_constraints(sets, cfg, r, x0)
            assert r.cost == pytest.approx(cost, rel=COST_RTOL, abs=1e-9)
            assert np.max(np.abs(r.inputs - u)) <= U_ATOL
        else:
            n_infeasible += 1
            assert ci in r.reason and cj in r.reason
    assert n_feasible >= 20 and n_infeasible >= 1, (n_feasible, n_infeasible)  # both branches exercised


def test_closed_loop_lap_completes_every_transition_within_n_steps(setup):
    ws, cfg, sets, mpc = setup
    x = np.array([0.2, 0.6, 0.0, 0.0])
    assert ws.cell_at(x[:2]) == "c31"
    for ci, cj in itertools.pairwise(LAP):
        Ac, bc = sets.invariant_hrep(cj)
        for n in range(cfg.horizon + 1):
            r = mpc.step(x, (ci, cj), n)
            assert_satisfies_constraints(sets, cfg, r, x)
            x = r.states[1]
            if np.max(Ac @ x - bc) <= TOL:
                break
        else:
            pytest.fail(f"{ci} → {cj} did not reach C_{cj} within N steps")
        assert n + 1 <= cfg.horizon


def test_stay_holds_inside_the_invariant_set(setup):
    _, cfg, sets, mpc = setup
    V = vertices(*sets.invariant_hrep("c23"))
    x = V[np.argmax(np.abs(V[:, 2]) + np.abs(V[:, 3]))]  # a fast vertex: must brake inside the cell
    Ai, bi = sets.invariant_hrep("c23")
    for step in range(25):
        r = mpc.step(x, ("c23", "c23"), min(step, cfg.horizon))
        assert_satisfies_constraints(sets, cfg, r, x)
        x = r.states[1]
        assert np.max(Ai @ x - bi) <= TOL
    assert np.allclose(x, sets.target("c23"), atol=2e-3)


def test_failures_are_results_naming_the_cells(setup):
    _, cfg, sets, mpc = setup
    centre = sets.target("c11")
    r = mpc.step(centre, ("c11", "c13"), 0)
    assert not r.success and "c11" in r.reason and "c13" in r.reason and "touch" in r.reason
    assert r.states.shape == (cfg.horizon + 1, 4) and np.isnan(r.cost)
    r = mpc.step(centre, ("c11", "c22"), 0)
    assert not r.success and "not convex" in r.reason
    r = mpc.step(np.array([0.2, 0.6, 0.0, 0.0]), ("c11", "c12"), 0)  # start in c31
    assert not r.success and "outside" in r.reason and "c11" in r.reason and "c12" in r.reason
    fast = np.array([0.23, 0.125, 0.3, 0.0])  # in c11 ⊖ B_δ but too fast to stop: outside C_c11
    r = mpc.step(fast, ("c11", "c12"), 0)
    assert not r.success and "C_c11" in r.reason
    r = mpc.step(np.array([0.05, 0.6, 0.0, 0.0]), ("c31", "c21"), 14)  # 1 step left, far away
    assert not r.success and "infeasible" in r.reason and "C_c21" in r.reason
    r = mpc.step(centre, ("c11", "c12"), cfg.horizon)  # n = N: must already be in C_c12
    assert not r.success and "C_c12" in r.reason
    r = mpc.step(sets.target("c12"), ("c11", "c12"), cfg.horizon)
    assert r.success
    r = mpc.step(centre, ("c11", "nope"), 0)
    assert not r.success and "nope" in r.reason
    r = mpc.step(centre, ("c11", "c12"), cfg.horizon + 2)
    assert not r.success and "n = 17" in r.reason


def test_caller_bugs_raise(setup):
    ws, cfg, sets, mpc = setup
    with pytest.raises(ValueError, match="state"):
        mpc.step(np.zeros(3), ("c11", "c12"), 0)
    with pytest.raises(ValueError, match="`n`"):
        mpc.step(np.zeros(4), ("c11", "c12"), -1)
    with pytest.raises(ValueError, match="dv_max"):
        TransitionMpc(ws, sets, dataclasses.replace(cfg, dv_max=0.02))


def test_warm_start_and_other_solvers_give_the_same_optimum(setup):
    ws, cfg, sets, mpc = setup
    x0 = np.array([0.2, 0.6, 0.0, 0.0])
    a = mpc.step(x0, ("c31", "c21"), 0)
    b = mpc.step(x0, ("c31", "c21"), 0)  # warm-started from the shifted previous solution
    assert np.allclose(a.inputs, b.inputs, atol=1e-10)
    for solver, atol in (("qpoases", 1e-8), ("osqp", 1e-5)):
        other = TransitionMpc(ws, sets, dataclasses.replace(cfg, solver=solver))
        r = other.step(x0, ("c31", "c21"), 0)
        assert_satisfies_constraints(sets, cfg, r, x0)
        assert np.max(np.abs(r.inputs - a.inputs)) <= atol
        assert r.cost == pytest.approx(a.cost, rel=1e-5)


def test_highs_is_refused():
    with pytest.raises(ValueError, match="highs"):
        MpcConfig(solver="highs")


@pytest.mark.parametrize("cj", ["c24", "c22", "c33", "c13"])
def test_recursive_feasibility_from_anywhere_in_the_invariant_set(setup, cj):
    """The guarantee behind the shrinking window: from any start in C_ci (vertices included), applying
    u[0] and calling again with n + 1 never fails and enters C_cj within N steps."""
    _, cfg, sets, mpc = setup
    rng = np.random.default_rng(11)
    V = vertices(*sets.invariant_hrep("c23"))
    starts = list(V[rng.choice(len(V), 6, replace=False)]) + list(_sample(sets, "c23", rng, 4))
    for x in starts:
        x0 = x
        for n in range(cfg.horizon + 1):
            r = mpc.step(x, ("c23", cj), n)
            assert_satisfies_constraints(sets, cfg, r, x)
            x = r.states[1]
            if sets.in_invariant(cj, x, tol=TOL):
                break
        else:
            pytest.fail(f"from {x0} c23 → {cj} did not complete within N = {cfg.horizon} steps")


def test_start_state_check_agrees_with_the_reference_function(setup):
    """The MPC's cached start-state check (the constraints on x[0]) decides like ``reach.start_violation``
    on random states around the tube, for windows below N (tube × V) and at N (C_cj)."""
    from hiercon_mj.sets.reach import start_violation

    _, cfg, sets, mpc = setup
    rng = np.random.default_rng(5)
    seen = {True: 0, False: 0}
    for _ in range(60):
        ci, cj = ("c23", "c24") if rng.random() < 0.5 else ("c23", "c13")
        n = int(rng.choice([1, 7, cfg.horizon]))
        x0 = np.concatenate([rng.uniform([0.45, 0.2], [1.05, 0.8]), rng.uniform(-0.2, 0.2, 2)])
        v = start_violation(x0, sets.tube_hrep(ci, cj), sets.invariant_hrep(cj), horizon=cfg.horizon,
                            v_max=cfg.v_max, n=n)
        outside = v > cfg.constraint_tol
        r = mpc.step(x0, (ci, cj), n)
        seen[outside] += 1
        if outside:
            assert not r.success and "outside" in r.reason, (x0, n, r.reason)
        else:
            assert "outside" not in r.reason, (x0, n, r.reason)
    assert seen[True] >= 10 and seen[False] >= 5, seen


def test_mpcs_sharing_a_row_cache_solve_as_one_with_its_own(setup):
    ws, cfg, sets, _ = setup
    shared: dict = {}
    a, b = TransitionMpc(ws, sets, cfg, row_cache=shared), TransitionMpc(ws, sets, cfg, row_cache=shared)
    own = TransitionMpc(ws, sets, cfg)
    x = np.concatenate([sets.target("c31")[:2], [0.0, 0.0]])
    for n in range(3):
        ra, rb, ro = a.step(x, ("c31", "c21"), n), b.step(x, ("c31", "c21"), n), own.step(x, ("c31", "c21"), n)
        assert ra.success and rb.success and ro.success
        np.testing.assert_array_equal(ra.states, ro.states)
        np.testing.assert_array_equal(rb.inputs, ro.inputs)
    assert set(shared) == {("c31", "c21", n) for n in range(3)} and a._rows is b._rows is shared
