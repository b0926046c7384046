"""The thesis scenarios and the team scenario, end to end from the experiment files (with the real
middle-layer transition filter), the ``hiercon plan`` command and the planning benchmark."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import pytest

from hiercon_mj.cli import main
from hiercon_mj.experiment import load_experiment
from hiercon_mj.planning import Planner
from hiercon_mj.runtime.setup import plan_experiment, planner_for
from hiercon_mj.spec import evaluate, translate

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"

#: The accepting runs the thesis reports (prefix, suffix), see the seed notes.
REPORTED = {
    "thesis_ch7": (
        ["c31", "c21", "c11", "c12"],
        ["c13", "c14", "c24", "c34", "c44", "c45", "c35", "c34", "c24", "c14", "c13", "c12", "c11", "c12"],
    ),
    "lab_case1": (["c11", "c12", "c11"], ["c21", "c22", "c23", "c22", "c12", "c11"]),
    "lab_case2": (["c11", "c12", "c13"], ["c14", "c24", "c34", "c35", "c34", "c24", "c14", "c13", "c12", "c11"]),
}


@pytest.fixture(scope="module")
def planners():
    out = {}
    for name in [*REPORTED, "team3"]:
        exp = load_experiment(EXPERIMENTS / f"{name}.toml")
        out[name] = (exp, planner_for(exp))
    return out


@pytest.mark.parametrize("name", list(REPORTED))
def test_thesis_runs_are_valid_here_and_ours_is_no_costlier(planners, name):
    exp, planner = planners[name]
    prefix, suffix = REPORTED[name]
    if not planner.s3.has_edge(suffix[-1], suffix[0]):
        # Case 2 as printed does not close (c11 -> c14 is no transition): the listing dropped the way back
        # to where the cycle starts. Read it as closing along the shortest S3 path (c11, c12, c13 -> c14).
        import networkx as nx

        suffix = [*suffix, *nx.shortest_path(planner.s3, suffix[-1], suffix[0])[1:-1]]
    # the reported run is a valid accepting run of our model: transitions in the filtered S3, word accepted
    run = [*prefix, *suffix, suffix[0]]
    for a, b in itertools.pairwise(run):
        assert planner.s3.has_edge(a, b), (name, a, b)
    word_u = [planner.valuation((c,)) for c in prefix]
    word_v = [planner.valuation((c,)) for c in suffix]
    assert evaluate(planner.formula_text, word_u, word_v)
    reported_cost = len(prefix) + exp.planning.beta * len(suffix)  # moves: one per cell of each part
    plan = planner.plan(planner.experiment_start(exp))
    assert plan.robots["elisa1"].run[0] == prefix[0]
    assert evaluate(plan.formula, plan.word.prefix, plan.word.cycle)
    assert plan.cost <= reported_cost
    # the thesis's state-based automaton: deterministic, 3 states, as the thesis reports (the planner plans
    # on Spot's generalized Büchi automaton, 2 states with 2 marks, for the lasso objective)
    assert translate(planner.formula_text, deterministic=True).num_states == 3


def test_thesis_ch7_optimum_is_the_manhattan_lasso(planners):
    exp, planner = planners["thesis_ch7"]
    start = planner.experiment_start(exp)
    # the literature's objective: the prefix ends at the accepting state where the cycle starts (the
    # thesis's 18 moves, our 16): c31 -> c11 is 2 moves (Manhattan), c11 <-> c45 is 7 each way
    anchor = Planner.from_config(exp.workspace, exp.spec, dataclasses.replace(exp.planning, objective="anchor"),
                                 ["elisa1"], transition_filter=planner.transition_filter).plan(start)
    assert (anchor.prefix_cost, anchor.suffix_cost) == (2.0, 14.0)
    assert anchor.robots["elisa1"].suffix[0] == "c11"
    # the spec's optimum: start on the cycle, c31 -> c11 (2) -> c45 (7) -> c31 (5 = |4-3| + |5-1|)
    plan = planner.plan(start)
    assert (plan.prefix_cost, plan.suffix_cost) == (0.0, 14.0)
    assert plan.robots["elisa1"].suffix[0] == "c31"
    assert len(planner.transition_filter.removed) > 0
    assert all(abs(int(a[1]) - int(b[1])) + abs(int(a[2]) - int(b[2])) == 2
               for a, b, _ in planner.transition_filter.removed)


def test_team3_plan_couples_robots_and_respects_exclusion(planners):
    exp, planner = planners["team3"]
    plan = planner.plan(planner.experiment_start(exp))
    assert evaluate(plan.formula, plan.word.prefix, plan.word.cycle)
    run = [*plan.team_prefix, *plan.team_suffix, plan.team_suffix[0]]
    for a, b in itertools.pairwise(run):
        assert len(set(b)) == 3  # no shared cell
        for i, j in itertools.combinations(range(3), 2):
            assert not (a[i] == b[j] and a[j] == b[i] and a[i] != a[j])  # no swap
    # simultaneous visits: one configuration of the cycle has everybody home, one everybody at the goal
    assert any({"b_1", "b_2", "b_3"} <= v for v in plan.word.cycle)
    assert any({"g_1", "g_2", "g_3"} <= v for v in plan.word.cycle)
    for i, name in enumerate(planner.robot_names):
        assert plan.robots[name].suffix == [c[i] for c in plan.team_suffix]


def test_plan_experiment_matches_planner(planners):
    exp, planner = planners["lab_case2"]
    plan = plan_experiment(exp, transition_filter=planner.transition_filter)
    assert plan.cost == planner.plan(planner.experiment_start(exp)).cost


def test_cli_plan_json(capsys):
    assert main(["plan", str(EXPERIMENTS / "thesis_ch7.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"robots", "formula", "word", "cost", "automaton_states", "product_states", "time_ms",
                        "setup_ms", "total_ms"}
    assert out["total_ms"] >= out["setup_ms"] + out["time_ms"] > 0
    assert [*out["robots"]["elisa1"]["prefix"], *out["robots"]["elisa1"]["suffix"]][0] == "c31"
    assert out["formula"] == "GFb & G(b -> (X!b U Fg)) & G!(b & g) & G!d"
    assert evaluate(out["formula"], [set(x) for x in out["word"]["prefix"]], [set(x) for x in out["word"]["cycle"]])
    assert out["cost"] == 14.0
    assert out["removed_transitions"] and len(out["removed_transitions"][0]) == 3


def test_cli_plan_into_a_closed_pipe_ends_quietly():
    """``hiercon plan FILE --json | head``: the reader goes away before the output is written."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(EXPERIMENTS.parent)}
    p = subprocess.Popen([sys.executable, "-m", "hiercon_mj.cli", "plan", str(EXPERIMENTS / "team3.toml"), "--json",
                          "--no-check-transitions"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    p.stdout.close()  # nobody reads: every write to stdout fails with EPIPE
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert "BrokenPipeError" not in err and "Traceback" not in err, err
    assert p.returncode == 141  # ExitCode.BROKEN_PIPE


def test_planner_from_workspace_spec_and_planning_config(planners):
    from hiercon_mj.planning import workspace_from_config

    exp, planner = planners["team3"]
    ws = workspace_from_config(exp.workspace)
    p2 = Planner.from_config(ws, exp.spec, exp.planning, [r.name for r in exp.robots],
                             transition_filter=planner.transition_filter)
    p3 = Planner.from_config(exp.workspace, exp.spec, exp.planning, [r.name for r in exp.robots],
                             transition_filter=planner.transition_filter)
    start = planner.experiment_start(exp)
    expected = planner.plan(start)
    for p in (p2, p3):
        plan = p.plan(start)
        assert plan.cost == expected.cost and plan.team_suffix == expected.team_suffix
    from hiercon_mj.errors import SpecError
    from hiercon_mj.planning.config import SpecConfig

    with pytest.raises(SpecError, match="exactly one"):
        Planner.from_config(ws, SpecConfig(), exp.planning, ["r"])


def test_cli_plan_text_prints_removed_transitions(capsys):
    assert main(["plan", str(EXPERIMENTS / "lab_case1.toml")]) == 0
    text = capsys.readouterr().out
    assert "transitions removed" in text and "c11 -> c22" in text
    assert "elisa1: prefix" in text


def test_cli_plan_error_is_clean(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "x"\n[workspace]\nlabels = { c11 = "b" }\n[spec]\nformula = "G F zz"\n'
        '[planning]\ncheck_transitions = false\n[[robots]]\nname = "r"\nstart = [0.1, 0.1]\n'
    )
    assert main(["plan", str(bad)]) == 2
    assert "'zz'" in capsys.readouterr().err


def test_bench_planning_quick_runs():
    from hiercon_mj.bench import run_benchmark

    res = run_benchmark("planning", quick=True)
    assert res.median_ms > 0 and res.baseline_median_ms > 0
    assert [r["robots"] for r in res.rows] == [1, 1, 2, 3, 3, 2]
    assert all(r["gap"] == 0.0 and r["lower_bound"] == r["cost"] and r["grid"] == "4x5" for r in res.rows[1:4])
    # the coupled shapes of issue 32: exact (tensor engine), planned twice to the same plan
    assert [r["grid"] for r in res.rows[4:]] == ["5x5", "4x6"]
    assert all(r["engine"] == "tensor" and r["gap"] == 0.0 and len(r["plan_hash"]) == 10 for r in res.rows[4:])
