"""``hiercon bench planning``: formula → optimal plan, ours vs the thesis-style NetworkX planner.

Rows: the single-robot thesis scenario (ch. 7) end to end (Spot translation, transition tables, search;
S3 with the middle layer's transition filter is built once beforehand, as both planners need it), timed
with the literature's ``"anchor"`` objective against the baseline (``planning.baseline``: full product as
a ``networkx.DiGraph`` + ``nx`` shortest paths, the thesis's way; both must agree on the cost, checked)
and with the default ``"lasso"`` objective; then teams with one coupled formula on 4 × 5, 6 × 6 and
10 × 10 grids: ``robots``, ``grid``, ``engine``, ``time_ms`` (search), ``total_ms`` (workspace, S3,
automaton and search), ``cost``, ``lower_bound`` (proven, for every plan), ``gap`` (cost / lower_bound
- 1, 0 when exact), ``product_states`` (exact engines) and ``explicit_ms`` (the explicit engine on the same
problem, up to 3 robots). Each team row runs in a child process capped at 120 s. The default run has the
rows that finish in about a minute; ``HIERCON_BENCH_FULL=1`` adds every team size up to 10 on every grid.
Then the coupled shapes of issue 32 (:data:`COUPLED`, every mode): three robots swapping sides on a 5 × 5
grid with a wall (a one-state TGBA with three marks), two robots alternating visits on 4 × 6 (a 5-state
TGBA, with the lap search), planned twice (the plans must be equal) with the row's ``plan_hash``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time

from hiercon_mj.bench import BenchResult, median, p95, time_calls
from hiercon_mj.experiment import load_experiment
from hiercon_mj.planning.baseline import baseline_plan
from hiercon_mj.planning.planner import Planner
from hiercon_mj.planning.s3 import build_s3
from hiercon_mj.planning.workspace import grid_workspace, workspace_from_config
from hiercon_mj.resources import scenario_path
from hiercon_mj.spec.automaton import translate

_EXPERIMENTS = scenario_path().parent  # the shipped scenarios (package data)

#: Team benchmark: 2 × 2 home area b at c11, 2 × 2 goal area g at c45, danger d at c14 and c32.
TEAM_LABELS = {
    "c11": "b", "c12": "b", "c21": "b", "c22": "b",
    "c34": "g", "c35": "g", "c44": "g", "c45": "g",
    "c14": "d", "c32": "d",
}
TEAM_STARTS = ("c13", "c31", "c25", "c15")


def team_formula(n: int) -> str:
    """All ``n`` robots home together and at the goal together, infinitely often; nobody in danger."""
    home = " & ".join(f"b_{i}" for i in range(1, n + 1))
    goal = " & ".join(f"g_{i}" for i in range(1, n + 1))
    return f"G F ({home}) & G F ({goal}) & G !d"


def _thesis_rows(quick: bool) -> tuple[dict, float, float]:
    exp = load_experiment(_EXPERIMENTS / "thesis_ch7.toml")
    workspace = workspace_from_config(exp.workspace)
    from hiercon_mj.sets import transition_filter_for

    s3 = build_s3(workspace, transition_filter=transition_filter_for(workspace, exp.mpc))
    formula = exp.spec.formula
    start = Planner(workspace, ["r"], formula, s3=s3).start_cells_at([exp.robots[0].start])

    anchor = dataclasses.replace(exp.planning, objective="anchor")
    lasso = dataclasses.replace(exp.planning, objective="lasso")

    def ours(config=anchor):
        return Planner(workspace, ["r"], formula, s3=s3, deterministic=exp.spec.deterministic,
                       config=config).plan(start)

    def base():
        return baseline_plan(s3, formula, start, deterministic=exp.spec.deterministic, beta=exp.planning.beta)

    plan = ours()
    bcost = base()[0]
    if abs(plan.cost - bcost) > 1e-9:
        raise RuntimeError(f"thesis scenario: ours cost {plan.cost} != baseline cost {bcost}")
    best = ours(lasso)
    if best.cost > plan.cost + 1e-9:
        raise RuntimeError(f"thesis scenario: the lasso optimum {best.cost} is above the anchor's {plan.cost}")
    reps = 20 if quick else 200
    t_ours = time_calls(ours, repeat=reps, warmup=3)
    t_lasso = time_calls(lambda: ours(lasso), repeat=reps, warmup=3)
    t_base = time_calls(base, repeat=max(5, reps // 10), warmup=1)
    aut = translate(formula, deterministic=exp.spec.deterministic)
    t_translate = time_calls(lambda: translate(formula, deterministic=exp.spec.deterministic), repeat=reps, warmup=3)
    t_search = time_calls(
        lambda: Planner(workspace, ["r"], aut, s3=s3, config=anchor).plan(start), repeat=reps, warmup=3
    )
    row = {
        "case": "thesis_ch7 (1 robot, filtered S3), anchor objective as the baseline",
        "spot_translate_median_ms": median(t_translate),
        "ours_without_translation_median_ms": median(t_search),
        "robots": 1,
        "cost": plan.cost,
        "automaton_states": plan.stats["automaton_states"],
        "product_states": plan.stats["product_states"],
        "product_edges": plan.stats["product_edges"],
        "ours_median_ms": median(t_ours),
        "ours_p95_ms": p95(t_ours),
        "baseline_median_ms": median(t_base),
        "lasso_cost": best.cost,
        "lasso_median_ms": median(t_lasso),
        "lasso_p95_ms": p95(t_lasso),
    }
    return row, median(t_ours), median(t_base)


def team_layout(rows: int, cols: int, n: int) -> tuple[dict[str, str], tuple[str, ...], str]:
    """Labels, start cells and the coupled formula of the ``n``-robot team benchmark on a grid.

    The 4 × 5 grid with up to 4 robots keeps :data:`TEAM_LABELS` / :data:`TEAM_STARTS` (home b and goal g
    of 4 cells each, danger d). Otherwise home b is the ``n`` cells nearest ``c11`` and goal g the ``n``
    cells nearest the opposite corner; the robots start at home (robot i on the i-th home cell: the team
    shuttles between its dock and the goal); the formula is :func:`team_formula` without ``G !d``.
    """
    if (rows, cols) == (4, 5) and n <= len(TEAM_STARTS):
        return dict(TEAM_LABELS), TEAM_STARTS[:n], team_formula(n)
    if 2 * n > rows * cols:
        raise ValueError(f"{n} robots need 2n <= {rows * cols} cells for disjoint home and goal areas")
    sep = "" if rows < 10 and cols < 10 else "_"
    cells = [(i, j) for i in range(1, rows + 1) for j in range(1, cols + 1)]
    name = lambda c: f"c{c[0]}{sep}{c[1]}"  # noqa: E731
    home = sorted(cells, key=lambda c: (c[0] + c[1], c[0]))[:n]
    goal = sorted((c for c in cells if c not in home), key=lambda c: (rows - c[0] + cols - c[1], -c[0]))[:n]
    labels = {name(c): "b" for c in home} | {name(c): "g" for c in goal}
    starts = tuple(name(c) for c in home)
    f = team_formula(n).replace(" & G !d", "")
    return labels, starts, f


def _team_row(rows: int, cols: int, n: int, with_explicit: bool) -> dict:
    """One team row (run in a child process, so that a cap can stop it)."""
    labels, starts, formula = team_layout(rows, cols, n)
    t0 = time.perf_counter()
    workspace = grid_workspace(rows, cols, labels=labels)
    s3 = build_s3(workspace)  # cells that share an edge: 4-neighbourhood plus stays
    names = [f"r{i + 1}" for i in range(n)]
    planner = Planner(workspace, names, formula, s3=s3, gap_goal=0.05)  # large teams: stop at a 5 % certificate
    plan = planner.plan(starts)
    total = (time.perf_counter() - t0) * 1e3
    row = {
        "case": f"team of {n}, {rows}x{cols} grid, all home together and all at the goal together",
        "robots": n,
        "grid": f"{rows}x{cols}",
        "engine": plan.stats["engine"],
        "time_ms": plan.stats["time_ms"],
        "total_ms": total,
        "cost": plan.cost,
        "lower_bound": plan.stats["lower_bound"],
        "gap": plan.stats["gap"],
        "product_states": plan.stats["product_states"] if plan.stats["product_states"] >= 0 else None,
        "automaton_states": plan.stats["automaton_states"],
        "explicit_ms": None,
    }
    if with_explicit and plan.stats["engine"] != "cpsat":
        t1 = time.perf_counter()
        other = Planner(workspace, names, formula, s3=s3, engine="explicit").plan(starts)
        row["explicit_ms"] = (time.perf_counter() - t1) * 1e3
        if abs(other.cost - plan.cost) > 1e-9:
            raise RuntimeError(f"team of {n} on {rows}x{cols}: explicit cost {other.cost} != {plan.cost}")
    return row


#: Coupled team shapes (issue 32): name → (rows, cols, obstacles, labels, formula, start cells).
COUPLED: dict[str, tuple[int, int, tuple[str, ...], dict[str, str], str, tuple[str, ...]]] = {
    "swap sides, 3 robots, 5x5 with a wall": (
        5, 5, ("c23", "c33", "c43"), {"c11": "a", "c15": "b", "c51": "c", "c55": "o"},
        "G F (a_1 & b_2) & G F (b_1 & a_2) & G F c_3 & G !o", ("c12", "c14", "c31"),
    ),
    "alternate visits, 2 robots, 4x6": (
        4, 6, (), {"c11": "a", "c12": "a", "c46": "b", "c36": "b", "c23": "d", "c33": "d"},
        "G F a_1 & G F a_2 & G(a_1 -> (a_1 U (!a_1 U a_2))) & G(a_2 -> (a_2 U (!a_2 U a_1))) & G F b_1 & G !d",
        ("c44", "c14"),
    ),
}


def plan_hash(plan: object) -> str:
    """A short digest of a plan's team prefix and cycle (equal plans, equal hashes)."""
    text = repr((list(plan.team_prefix), list(plan.team_suffix)))  # type: ignore[attr-defined]
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def coupled_row(name: str) -> dict:
    """One :data:`COUPLED` row: the default engine's plan, twice (``RuntimeError`` if the plans differ)."""
    rows, cols, obstacles, labels, formula, start = COUPLED[name]
    t0 = time.perf_counter()
    workspace = grid_workspace(rows, cols, labels=labels, obstacles=obstacles)
    names = [f"r{i + 1}" for i in range(len(start))]
    planner = Planner(workspace, names, formula)
    plan = planner.plan(start)
    total = (time.perf_counter() - t0) * 1e3
    again = Planner(workspace, names, formula).plan(start)
    if plan_hash(again) != plan_hash(plan):
        raise RuntimeError(f"{name}: two plans of the same problem differ")
    return {
        "case": f"coupled: {name} ({formula})", "robots": len(start), "grid": f"{rows}x{cols}",
        "engine": plan.stats["engine"], "time_ms": plan.stats["time_ms"], "total_ms": total, "cost": plan.cost,
        "lower_bound": plan.stats["lower_bound"], "gap": plan.stats["gap"],
        "product_states": plan.stats["product_states"], "automaton_states": plan.stats["automaton_states"],
        "explicit_ms": None, "plan_hash": plan_hash(plan),
    }


def _child(queue: object, fn: object, args: tuple) -> None:
    try:
        queue.put(("ok", fn(*args)))  # type: ignore[attr-defined, operator]
    except Exception as exc:  # reported in the row, the benchmark goes on
        queue.put(("error", f"{type(exc).__name__}: {exc}"))  # type: ignore[attr-defined]


def _capped_row(rows: int, cols: int, n: int, *, with_explicit: bool, cap_s: float) -> dict:
    """:func:`_team_row` in a child process, stopped after ``cap_s`` seconds (the row then says so)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue, _team_row, (rows, cols, n, with_explicit)))
    t0 = time.perf_counter()
    proc.start()
    try:
        kind, value = queue.get(timeout=cap_s)
    except Exception:
        kind, value = "timeout", None
    proc.join(timeout=1.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if kind == "ok":
        return value
    base = {"case": f"team of {n}, {rows}x{cols} grid", "robots": n, "grid": f"{rows}x{cols}", "engine": None,
            "time_ms": None, "total_ms": (time.perf_counter() - t0) * 1e3, "cost": None, "lower_bound": None,
            "gap": None, "product_states": None, "explicit_ms": None}
    base["error"] = f"stopped at the {cap_s:g} s cap" if kind == "timeout" else value
    return base


#: Team rows: (rows, cols, team sizes) by mode. ``full`` is what the documentation's table (performance.md) reports.
TEAM_SIZES = {
    "quick": ((4, 5, (1, 2, 3)),),
    "default": ((4, 5, (1, 2, 3, 4)), (6, 6, (1, 2, 3)), (10, 10, (1, 2))),
    "full": ((4, 5, tuple(range(1, 11))), (6, 6, tuple(range(1, 11))), (10, 10, tuple(range(1, 11)))),
}


def _team_rows(quick: bool) -> list[dict]:
    mode = "quick" if quick else ("full" if os.environ.get("HIERCON_BENCH_FULL") else "default")
    rows = []
    for r, c, sizes in TEAM_SIZES[mode]:
        for n in sizes:
            if quick:
                rows.append(_team_row(r, c, n, n <= 2))
            else:
                rows.append(_capped_row(r, c, n, with_explicit=n <= 3, cap_s=120.0))
    rows.extend(coupled_row(name) for name in COUPLED)
    return rows


def run(*, quick: bool = False) -> BenchResult:
    """Run the planning benchmark (``quick``: fewer repetitions, teams up to 3)."""
    thesis_row, ours_ms, base_ms = _thesis_rows(quick)
    rows = [thesis_row, *_team_rows(quick)]
    return BenchResult(
        name="planning",
        median_ms=ours_ms,
        baseline_median_ms=base_ms,
        rows=rows,
        baseline="thesis-style: full product as networkx DiGraph + nx shortest paths",
        extra={"goal_single_robot_ms": 2.0, "goal_three_robots_4x5_ms": 50.0, "goal_ten_robots_10x10_ms": 10000.0,
               "goal_gap": 0.05, "goal_coupled_three_robots_5x5_ms": 100.0},
    )
