"""``hiercon bench planning``: formula → optimal plan, ours vs the thesis-style NetworkX planner.

Rows: the single-robot thesis scenario (ch. 7) end to end (Spot translation, transition tables, search;
S3 with the middle layer's transition filter is built once beforehand, as both planners need it), then
teams of 1–4 robots on the 4 × 5 grid with one coupled formula. The baseline (``planning.baseline``:
full product as a ``networkx.DiGraph`` + ``nx`` shortest paths) runs for the sizes where it finishes in
reasonable time; both must agree on the optimal cost (checked, the benchmark fails otherwise).
"""

from __future__ import annotations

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

    def ours():
        return Planner(workspace, ["r"], formula, s3=s3, deterministic=exp.spec.deterministic,
                       config=exp.planning).plan(start)

    def base():
        return baseline_plan(s3, formula, start, deterministic=exp.spec.deterministic, beta=exp.planning.beta)

    plan = ours()
    bcost = base()[0]
    if abs(plan.cost - bcost) > 1e-9:
        raise RuntimeError(f"thesis scenario: ours cost {plan.cost} != baseline cost {bcost}")
    reps = 20 if quick else 200
    t_ours = time_calls(ours, repeat=reps, warmup=3)
    t_base = time_calls(base, repeat=max(5, reps // 10), warmup=1)
    aut = translate(formula, deterministic=exp.spec.deterministic)
    t_translate = time_calls(lambda: translate(formula, deterministic=exp.spec.deterministic), repeat=reps, warmup=3)
    t_search = time_calls(
        lambda: Planner(workspace, ["r"], aut, s3=s3, config=exp.planning).plan(start), repeat=reps, warmup=3
    )
    row = {
        "case": "thesis_ch7 (1 robot, filtered S3)",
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
    }
    return row, median(t_ours), median(t_base)


def _team_rows(quick: bool) -> list[dict]:
    workspace = grid_workspace(4, 5, labels=TEAM_LABELS)
    s3 = build_s3(workspace)  # unfiltered: corner neighbours included (denser, harder product)
    sizes = (1, 2, 3) if quick else (1, 2, 3, 4)
    rows = []
    for n in sizes:
        formula = team_formula(n)
        start = TEAM_STARTS[:n]
        names = [f"r{i + 1}" for i in range(n)]

        def ours(formula=formula, start=start, names=names):
            return Planner(workspace, names, formula, s3=s3).plan(start)

        plan = ours()
        reps = 1 if n >= 4 else (3 if quick else 10)
        t_ours = time_calls(ours, repeat=reps, warmup=0)
        row = {
            "case": f"team of {n}, 4x5 grid with corner moves",
            "robots": n,
            "cost": plan.cost,
            "automaton_states": plan.stats["automaton_states"],
            "product_states": plan.stats["product_states"],
            "product_edges": plan.stats["product_edges"],
            "ours_median_ms": median(t_ours),
            "baseline_median_ms": None,
        }
        if n <= 2:
            t0 = time.perf_counter()
            bcost = baseline_plan(s3, formula, start)[0]
            row["baseline_median_ms"] = (time.perf_counter() - t0) * 1e3
            if abs(bcost - plan.cost) > 1e-9:
                raise RuntimeError(f"team of {n}: ours cost {plan.cost} != baseline cost {bcost}")
        rows.append(row)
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
        extra={"goal_single_robot_ms": 2.0, "goal_three_robots_ms": 1000.0},
    )
