"""Workspace sets: which transitions the middle layer can perform, the S3 filter, and the disk cache."""

from __future__ import annotations

import dataclasses
import itertools
import sys

import numpy as np
import pytest

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.mpc import MpcConfig, TransitionMpc
from hiercon_mj.planning.workspace import Workspace, grid_workspace, make_cell
from hiercon_mj.sets import compute_sets, default_cache_dir, transition_filter_for
from hiercon_mj.sets.hpoly import vertices
from hiercon_mj.sets.reach import check_inclusion


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.getbasetemp() / "hiercon_sets_cache"


@pytest.fixture(scope="session")
def grid():
    return grid_workspace(4, 5, labels={"c11": "b", "c45": "g"})


@pytest.fixture(scope="session")
def grid_sets(grid, cache_dir):
    return compute_sets(grid, MpcConfig(), cache_dir=cache_dir)


def _edge_neighbours(name_a: str, name_b: str) -> bool:
    (ia, ja), (ib, jb) = (int(name_a[1]), int(name_a[2])), (int(name_b[1]), int(name_b[2]))
    return abs(ia - ib) + abs(ja - jb) == 1


def test_grid_removes_exactly_the_diagonal_neighbours(grid, grid_sets):
    removed = {(a, b) for a, b, _ in grid_sets.removed}
    touching = {(a, b) for a, b in itertools.permutations(grid.names, 2) if grid.touching(a, b)}
    diagonal = {(a, b) for a, b in touching if not _edge_neighbours(a, b)}
    assert len(diagonal) == 48
    assert removed == diagonal
    for a, b, reason in grid_sets.removed:
        assert a in reason and b in reason and "not convex" in reason
    for a, b in touching - diagonal:
        assert grid_sets.feasible(a, b)
    for c in grid.names:
        assert grid_sets.feasible(c, c)
    assert not grid_sets.feasible("c11", "c13")
    assert "do not touch" in grid_sets.reason("c11", "c13")


def test_filter_is_a_callable_with_removed(grid, cache_dir):
    f = transition_filter_for(grid, MpcConfig(), cache_dir=cache_dir)
    assert f("c31", "c21") and f("c21", "c31") and f("c11", "c11")
    assert not f("c11", "c22")
    assert len(f.removed) == 48
    assert all(isinstance(r, tuple) and len(r) == 3 for r in f.removed)


def test_sets_attributes(grid, grid_sets):
    c = grid_sets.eroded["c23"]
    assert np.allclose(sorted(map(tuple, np.round(vertices(c.A, c.b), 12))),
                       sorted(itertools.product([0.51, 0.74], [0.26, 0.49])))  # c23: column 3, row 2
    assert grid_sets.invariant["c23"].A.shape[1] == 4
    tube = grid_sets.tube("c23", "c24")
    V = vertices(tube.A, tube.b)
    assert np.allclose(V.min(axis=0), [0.51, 0.26]) and np.allclose(V.max(axis=0), [0.99, 0.49])
    with pytest.raises(WorkspaceError, match="not convex"):
        grid_sets.tube("c11", "c22")
    assert np.allclose(grid_sets.target("c45"), [1.125, 0.875, 0.0, 0.0])


def test_translated_invariant_sets_are_control_invariant(grid_sets):
    """The memo shares C_p between cells by translation: check invariance of a far cell's own copy."""
    from scipy.optimize import linprog

    from hiercon_mj.sets.dynamics import double_integrator

    cfg = grid_sets.config
    A, B = double_integrator(cfg.period)
    for cell in ("c45", "c11"):
        H, h = grid_sets.invariant_hrep(cell)
        V = vertices(H, h)
        assert grid_sets.in_invariant(cell, grid_sets.target(cell))
        assert all(grid_sets.workspace.cell(cell).contains(v[:2]) for v in V)
        for v in V:
            res = linprog(np.zeros(2), A_ub=H @ B, b_ub=h - H @ A @ v + 1e-8,
                          bounds=[(-cfg.dv_max, cfg.dv_max)] * 2, method="highs")
            assert res.status == 0, f"vertex {v} of C_{cell} has no invariance input"


def test_translation_memo_matches_a_direct_check(grid_sets):
    """The per-direction memo is exact: recheck one pair (c34 → c44) from scratch."""
    cfg = grid_sets.config
    r = check_inclusion(grid_sets.invariant_hrep("c34"), grid_sets.tube_hrep("c34", "c44"),
                        grid_sets.invariant_hrep("c44"), period=cfg.period, horizon=cfg.horizon,
                        v_max=cfg.v_max, dv_max=cfg.dv_max)
    assert r.ok and r.vertices_checked == r.num_vertices > 0


def test_tube_memo_matches_closed_form_and_direct_computation(grid, grid_sets):
    """Tubes are shared between translated pairs: every edge pair's tube is the bounding rectangle of the
    two cells shrunk by δ (closed form for a grid); one pair per direction also equals the tube built
    from its own cells without the memo; errors name the pair asked for."""
    from hiercon_mj.sets.workspace_sets import _tube

    delta = grid_sets.config.delta

    def corners(A, b):
        return sorted(map(tuple, np.round(vertices(A, b), 9)))

    for ci, cj in itertools.permutations(grid.names, 2):
        if not grid.touching(ci, cj):
            continue
        if _edge_neighbours(ci, cj):
            both = np.vstack([grid.cell(ci).vertices, grid.cell(cj).vertices])
            lo, hi = both.min(axis=0) + delta, both.max(axis=0) - delta
            want = sorted(itertools.product(np.round([lo[0], hi[0]], 9), np.round([lo[1], hi[1]], 9)))
            assert corners(*grid_sets.tube_hrep(ci, cj)) == want, (ci, cj)
        else:
            with pytest.raises(WorkspaceError, match=f"'{ci}' and '{cj}'"):
                grid_sets.tube_hrep(ci, cj)
    for ci, cj in (("c23", "c24"), ("c23", "c22"), ("c23", "c33"), ("c23", "c13")):
        assert corners(*grid_sets.tube_hrep(ci, cj)) == corners(*_tube(grid, ci, cj, delta))
    for c in ("c11", "c45"):
        assert corners(*grid_sets.tube_hrep(c, c)) == corners(*grid_sets.eroded_hrep(c))


@pytest.fixture(scope="module")
def small_dv_sets(cache_dir):
    ws = grid_workspace(1, 2)
    cfg = MpcConfig(dv_max=0.008)
    return ws, cfg, compute_sets(ws, cfg, cache_dir=cache_dir)


def test_too_small_dv_max_removes_adjacent_transitions_with_a_witness(small_dv_sets):
    """dv_max = 0.008 cannot cross a 0.25 m cell from every state of C_pi in 15 steps; the reported
    vertex is confirmed infeasible by direct trajectory optimisation (the MPC QP at n = 0)."""
    ws, cfg, sets = small_dv_sets
    assert not sets.feasible("c11", "c12")
    reason = sets.reason("c11", "c12")
    assert "C_c11" in reason and "R_15(C_c12)" in reason
    vertex = np.array([float(s) for s in reason.split("from vertex (")[1].split(")")[0].split(",")])
    mpc = TransitionMpc(ws, sets, cfg)
    r = mpc.step(vertex, ("c11", "c12"), 0)
    assert not r.success and "infeasible" in r.reason
    # the rest of C_c11 is mostly fine: the centre at rest can go
    assert mpc.step(np.array([0.125, 0.125, 0.0, 0.0]), ("c11", "c12"), 0).success


def test_check_agrees_with_trajectory_optimisation_on_sampled_states(grid, grid_sets):
    """Feasible transition ⇒ the MPC QP (n = 0) is feasible from every sampled state of C_pi."""
    rng = np.random.default_rng(3)
    mpc = TransitionMpc(grid, grid_sets, MpcConfig())  # the config the fixture computed the sets for
    for ci, cj in [("c23", "c24"), ("c23", "c22"), ("c23", "c33"), ("c23", "c13")]:
        V = vertices(*grid_sets.invariant_hrep(ci))
        samples = list(V[rng.choice(len(V), 10, replace=False)])
        samples += list(rng.dirichlet(np.full(len(V), 0.3), size=15) @ V)
        for x in samples:
            r = mpc.step(x, (ci, cj), 0)
            assert r.success, r.reason


def test_non_box_workspace_uses_the_fixed_point(cache_dir):
    """Two triangles forming a square: union convex, invariant sets by the iteration, transition checked."""
    ws = Workspace([make_cell("lo", [[0, 0], [0.3, 0], [0.3, 0.3]]), make_cell("hi", [[0, 0], [0.3, 0.3], [0, 0.3]])])
    cfg = MpcConfig(dv_max=0.1)
    sets = compute_sets(ws, cfg, cache_dir=cache_dir)
    assert sets.methods["lo"].startswith("fixed point")
    assert sets.feasible("lo", "hi") and sets.feasible("hi", "lo")
    mpc = TransitionMpc(ws, sets, cfg)
    r = mpc.step(sets.target("lo"), ("lo", "hi"), 0)
    assert r.success, r.reason


def test_cache_hit_miss_and_corruption(tmp_path):
    ws = grid_workspace(1, 2)
    cfg = MpcConfig()
    first = compute_sets(ws, cfg, cache_dir=tmp_path)
    assert not first.from_cache
    files = list(tmp_path.glob("sets-*.npz"))
    assert len(files) == 1
    again = compute_sets(ws, cfg, cache_dir=tmp_path)
    assert again.from_cache
    assert again.removed == first.removed
    for c in ws.names:
        assert np.array_equal(again.invariant_hrep(c)[0], first.invariant_hrep(c)[0])
    # a changed parameter is a different key: recomputed, a second file
    other = compute_sets(ws, dataclasses.replace(cfg, dv_max=0.04), cache_dir=tmp_path)
    assert not other.from_cache and other.key != first.key
    assert len(list(tmp_path.glob("sets-*.npz"))) == 2
    # weights do not affect the sets: same key
    assert compute_sets(ws, dataclasses.replace(cfg, q=(1.0, 1.0, 1.0, 1.0)), cache_dir=tmp_path).from_cache
    # a corrupt file is recomputed and rewritten
    files[0].write_bytes(b"not an npz file")
    fixed = compute_sets(ws, cfg, cache_dir=tmp_path)
    assert not fixed.from_cache and fixed.removed == first.removed
    assert compute_sets(ws, cfg, cache_dir=tmp_path).from_cache
    # a truncated file (an interrupted copy) is recomputed too
    good = files[0].read_bytes()
    files[0].write_bytes(good[: len(good) // 2])
    again = compute_sets(ws, cfg, cache_dir=tmp_path)
    assert not again.from_cache and again.removed == first.removed
    assert files[0].read_bytes() != good[: len(good) // 2]  # rewritten
    assert not list(tmp_path.glob("*.tmp"))


def test_cache_write_failure_is_logged_not_fatal(tmp_path, caplog):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the cache folder should be", encoding="utf-8")
    with caplog.at_level("WARNING", logger="hiercon_mj.sets"):
        sets = compute_sets(grid_workspace(1, 2), MpcConfig(), cache_dir=blocker / "cache")
    assert sets.feasible("c11", "c12") and not sets.from_cache
    assert any("could not write the set cache" in r.getMessage() for r in caplog.records)


def test_cache_dir_default_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("HIERCON_CACHE", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    compute_sets(grid_workspace(1, 1), MpcConfig())
    assert list((tmp_path / "c").glob("sets-*.npz"))
    monkeypatch.delenv("HIERCON_CACHE")
    assert default_cache_dir().parts[-2:] == (".cache", "hiercon_mj")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the XDG base directories are Linux's")
def test_cache_dir_honours_xdg_cache_home(monkeypatch, tmp_path):
    # XDG Base Directory Specification 0.8 (specifications.freedesktop.org/basedir-spec): "$XDG_CACHE_HOME
    # defines the base directory relative to which user-specific non-essential data files should be stored.
    # If $XDG_CACHE_HOME is either not set or empty, a default equal to $HOME/.cache should be used."
    monkeypatch.delenv("HIERCON_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "hiercon_mj"
    compute_sets(grid_workspace(1, 1), MpcConfig())
    assert list((tmp_path / "xdg" / "hiercon_mj").glob("sets-*.npz"))
    for unset in ("", None):
        if unset is None:
            monkeypatch.delenv("XDG_CACHE_HOME")
        else:
            monkeypatch.setenv("XDG_CACHE_HOME", unset)
        assert default_cache_dir() == tmp_path / "home" / ".cache" / "hiercon_mj"


def test_a_cell_too_small_for_delta_is_an_error(tmp_path):
    ws = grid_workspace(1, 1, cell_size=0.015)
    with pytest.raises(WorkspaceError, match="c11"):
        compute_sets(ws, MpcConfig(), cache_dir=tmp_path)


@pytest.mark.parametrize(("dv_max", "feasible"), [(0.0085, False), (0.009, True), (0.05, True)])
def test_dv_max_threshold_claimed_in_the_config_docs(dv_max, feasible):
    """DV_MAX_REASON: adjacent 0.25 m cells at T = 1 s, N = 15 need dv_max >= 0.009; the default also keeps
    the interpolator's deviation 3/32·α·T·dv_max (α = 1) inside B_δ."""
    from hiercon_mj.mpc.config import DV_MAX_REASON

    cfg = MpcConfig(dv_max=dv_max)
    sets = compute_sets(grid_workspace(1, 2), cfg, use_cache=False)
    assert sets.feasible("c11", "c12") is feasible
    assert sets.feasible("c12", "c11") is feasible
    assert "0.0085" in DV_MAX_REASON and "0.009" in DV_MAX_REASON
    default = MpcConfig()
    assert 3 / 32 * 1.0 * default.period * default.dv_max <= default.delta / 2


def test_default_dv_max_also_passes_at_the_hardware_period():
    """DV_MAX_REASON: 'At T = 0.5 s (hardware) 0.05 passes the check too' (adjacent 0.25 m cells, N = 15)."""
    from hiercon_mj.mpc.config import DV_MAX_REASON

    assert "T = 0.5 s" in DV_MAX_REASON
    sets = compute_sets(grid_workspace(1, 2), MpcConfig(period=0.5), use_cache=False)
    assert sets.feasible("c11", "c12") and sets.feasible("c12", "c11")


def test_sets_take_their_own_parameters() -> None:
    """SetParams, or any config with T, N, v_max, dv_max, δ (MpcConfig), gives the same sets and cache key."""
    from hiercon_mj.mpc.config import MpcConfig
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.sets import SetParams, compute_sets
    from hiercon_mj.sets.workspace_sets import cache_key

    ws = grid_workspace(2, 2)
    mpc = MpcConfig(q=(1.0, 2.0, 3.0, 4.0))  # weights do not matter to the sets
    params = SetParams(period=1.0, horizon=15, v_max=0.5, dv_max=0.05, delta=0.01)
    assert mpc.set_params == params == SetParams.of(mpc)
    assert cache_key(ws, mpc) == cache_key(ws, params)
    a, b = compute_sets(ws, params, use_cache=False), compute_sets(ws, mpc, use_cache=False)
    assert a.config == params and a.removed == b.removed
    assert cache_key(ws, SetParams(1.0, 15, 0.5, 0.05, 0.02)) != cache_key(ws, params)
    with pytest.raises(ValueError, match="`delta` must be a positive number"):
        SetParams(1.0, 15, 0.5, 0.05, 0.0)
    with pytest.raises(TypeError, match="need period"):
        SetParams.of(object())
