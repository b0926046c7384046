"""The scenario generator (hiercon_mj.experiments.scenarios): Dwyer patterns mean what the pattern
catalogue says, files are a deterministic function of (seed, index), and every generated file loads,
plans, keeps its free cells connected and starts its robots in distinct free cells.

The pattern checks evaluate the generated formulas with the project's independent LTL evaluator
(hiercon_mj.spec.evaluate, written from the definition, not Spot) on hand-made lasso words whose verdict
follows from the patterns' English meaning on the Specification Patterns site ("Property Pattern Mappings
for LTL", Dwyer, Avrunin and Corbett, ICSE 1999): e.g. "P is false between Q and R" is violated by the
word Q, P, R and kept by Q, R, P.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest

from hiercon_mj.config import read_toml
from hiercon_mj.experiments.scenarios.generate import START_BORDER, generate, scenario
from hiercon_mj.experiments.scenarios.patterns import coupled, dwyer
from hiercon_mj.spec import evaluate

# -- Dwyer patterns: semantics on lasso words -------------------------------------------------------------

E: frozenset[str] = frozenset()


def _w(*letters: str) -> list[set[str]]:
    """Letters from strings: ``"pq"`` is {p, q}, ``""`` the empty letter (one-letter propositions)."""
    return [set(x) for x in letters]


@pytest.mark.parametrize(("pattern", "scope", "props", "prefix", "cycle", "expected"), [
    # P is false between Q and R: violated by Q P R, kept by Q R P and by P before Q
    ("absence", "between", {"p": "p", "q": "q", "r": "r"}, ["q", "p", "r"], [""], False),
    ("absence", "between", {"p": "p", "q": "q", "r": "r"}, ["q", "r", "p"], [""], True),
    ("absence", "between", {"p": "p", "q": "q", "r": "r"}, ["p", "q", "r"], [""], True),
    # ... and the scope is closed only by R: Q P without R is no violation (between needs F R)
    ("absence", "between", {"p": "p", "q": "q", "r": "r"}, ["q", "p"], [""], True),
    ("absence", "after", {"p": "p", "q": "q"}, ["q", "", "p"], [""], False),
    ("absence", "after", {"p": "p", "q": "q"}, ["p", "q"], [""], True),
    ("absence", "before", {"p": "p", "r": "r"}, ["p", "r"], [""], False),
    ("absence", "before", {"p": "p", "r": "r"}, ["r", "p"], [""], True),
    ("absence", "globally", {"p": "p"}, [""], ["", "p"], False),
    # P becomes true before R (and R need not come: the weak until)
    ("existence", "before", {"p": "p", "r": "r"}, ["r"], [""], False),
    ("existence", "before", {"p": "p", "r": "r"}, ["p", "r"], [""], True),
    ("existence", "before", {"p": "p", "r": "r"}, [], [""], True),
    ("existence", "after", {"p": "p", "q": "q"}, ["p", "q"], [""], False),
    ("existence", "after", {"p": "p", "q": "q"}, ["q", "", "p"], [""], True),
    ("existence", "between", {"p": "p", "q": "q", "r": "r"}, ["q", "r"], [""], False),
    ("existence", "between", {"p": "p", "q": "q", "r": "r"}, ["q", "p", "r"], [""], True),
    # universality of "not x" after Q
    ("universality", "after", {"p": "!x", "q": "q"}, ["q", "x"], [""], False),
    ("universality", "after", {"p": "!x", "q": "q"}, ["x", "q"], [""], True),
    ("universality", "before", {"p": "!x", "r": "r"}, ["x", "r"], [""], False),
    ("universality", "between", {"p": "!x", "q": "q", "r": "r"}, ["q", "r", "x"], [""], True),
    # S precedes P
    ("precedence", "globally", {"p": "p", "s": "s"}, ["p", "s"], [""], False),
    ("precedence", "globally", {"p": "p", "s": "s"}, ["s", "p"], [""], True),
    ("precedence", "globally", {"p": "p", "s": "s"}, [], [""], True),
    ("precedence", "after", {"p": "p", "s": "s", "q": "q"}, ["q", "p", "s"], [""], False),
    ("precedence", "after", {"p": "p", "s": "s", "q": "q"}, ["p", "q", "s", "p"], [""], True),
    ("precedence", "between", {"p": "p", "s": "s", "q": "q", "r": "r"}, ["q", "p", "r"], [""], False),
    # S responds to P
    ("response", "globally", {"p": "p", "s": "s"}, ["p"], [""], False),
    ("response", "globally", {"p": "p", "s": "s"}, ["p", "s"], [""], True),
    ("response", "between", {"p": "p", "s": "s", "q": "q", "r": "r"}, ["q", "p", "r"], [""], False),
    ("response", "between", {"p": "p", "s": "s", "q": "q", "r": "r"}, ["q", "p", "s", "r"], [""], True),
    ("response", "before", {"p": "p", "s": "s", "r": "r"}, ["p", "r", "s"], [""], False),
    ("response", "after", {"p": "p", "s": "s", "q": "q"}, ["q", "p"], [""], False),
    ("response", "after", {"p": "p", "s": "s", "q": "q"}, ["p", "q"], [""], True),
])
def test_dwyer_patterns_mean_what_the_catalogue_says(pattern, scope, props, prefix, cycle, expected) -> None:
    f = dwyer(pattern, scope, **props)
    assert evaluate(f, _w(*prefix), _w(*cycle)) is expected, f


def test_dwyer_names_what_is_missing() -> None:
    with pytest.raises(ValueError, match="needs `s`"):
        dwyer("response", "globally", p="a")
    with pytest.raises(ValueError, match="needs `r`"):
        dwyer("absence", "between", p="a", q="b")
    with pytest.raises(ValueError, match="unknown Dwyer scope 'until'"):
        dwyer("absence", "until", p="a")


def _team_word(*configs: tuple[str, str]) -> list[set[str]]:
    """Valuations of two robots' labels per configuration: ("a", "b") = robot 1 in a, robot 2 in b."""
    return [{f"{lab}_{i}" for i, lab in enumerate(cfg, 1) if lab} for cfg in configs]


def test_coupled_formulas() -> None:
    meet = coupled("meet", (1, 2), a="a", b="b")
    assert evaluate(meet, [], _team_word(("a", "a"), ("b", "b")))
    assert not evaluate(meet, [], _team_word(("a", ""), ("b", "a"), ("", "b")))  # never both in a
    mutex = coupled("mutex", (1, 2), a="g", b="b")
    assert evaluate(mutex, [], _team_word(("g", ""), ("", "g")))
    assert not evaluate(mutex, [], _team_word(("g", "g"), ("", "")))
    swap = coupled("swap", (1, 2), a="a", b="b")
    assert evaluate(swap, [], _team_word(("a", "b"), ("", ""), ("b", "a")))
    assert not evaluate(swap, [], _team_word(("a", "b"), ("", "")))
    alt = coupled("alternate", (1, 2), a="a", b="b")
    assert evaluate(alt, [], _team_word(("a", ""), ("", ""), ("", "a"), ("", "")))
    # robot 1 comes back to a before robot 2 had its turn
    assert not evaluate(alt, [], _team_word(("a", ""), ("", ""), ("a", ""), ("", ""), ("", "a"), ("", "")))
    with pytest.raises(ValueError, match="exactly 2"):
        coupled("swap", (1, 2, 3), a="a", b="b")


# -- determinism --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_same_seed_same_bytes(tmp_path) -> None:
    a = generate(3, 11, tmp_path / "a")
    b = generate(3, 11, tmp_path / "b")
    assert [p.name for p in a] == ["scen-s11-0000.toml", "scen-s11-0001.toml", "scen-s11-0002.toml"]
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes()
    assert scenario(11, 1).text().encode() == a[1].read_bytes()
    other = scenario(12, 1).text()
    assert other != a[1].read_text(encoding="utf-8")


def test_bad_arguments_are_named(tmp_path) -> None:
    from hiercon_mj.errors import ConfigError

    with pytest.raises(ConfigError, match="`--n` must be an integer >= 1, got 0"):
        generate(0, 1, tmp_path)
    with pytest.raises(ValueError, match="`seed` must be an integer >= 0, got -1"):
        scenario(-1, 0)


# -- validity -----------------------------------------------------------------------------------------------


def _box_of(ws: dict, name: str) -> tuple[float, float, float, float]:
    """The cell's box from the file alone (grid: c_ij spans x (j-1..j)·size, y (i-1..i)·size)."""
    if ws["type"] == "grid":
        i, j = int(name[1]), int(name[2])
        s = ws["cell_size"]
        return ((j - 1) * s, (i - 1) * s, j * s, i * s)
    cell = next(c for c in ws["cells"] if c["name"] == name)
    v = np.asarray(cell["vertices"], float)
    return (v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max())


def _free_cells(ws: dict) -> list[str]:
    if ws["type"] == "grid":
        obst = set(ws.get("obstacles", []))
        return [f"c{i}{j}" for i in range(1, ws["rows"] + 1) for j in range(1, ws["cols"] + 1)
                if f"c{i}{j}" not in obst]
    return [c["name"] for c in ws["cells"]]


def _edge_graph(ws: dict, cells: list[str]) -> nx.Graph:
    """Cells sharing an edge of positive length (boxes from the file, no project code)."""
    g = nx.Graph()
    g.add_nodes_from(cells)
    boxes = {c: _box_of(ws, c) for c in cells}
    for a in cells:
        for b in cells:
            if a < b:
                (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = boxes[a], boxes[b]
                ox = min(ax1, bx1) - max(ax0, bx0)
                oy = min(ay1, by1) - max(ay0, by0)
                if (abs(ox) < 1e-9 and oy > 1e-9) or (abs(oy) < 1e-9 and ox > 1e-9):
                    g.add_edge(a, b)
    return g


def check_valid(path) -> None:
    """Everything a generated file promises, checked from the file (and the planner for the plan)."""
    from hiercon_mj.api import load_experiment
    from hiercon_mj.runtime.setup import planner_for

    data = read_toml(path, what="experiment file")
    exp = load_experiment(path)
    ws = data["workspace"]
    free = _free_cells(ws)
    assert nx.is_connected(_edge_graph(ws, free)), f"{path.name}: free cells not edge-connected"
    labels = ws.get("labels", {})
    starts = []
    for r in data["robots"]:
        x, y = r["start"]
        inside = [c for c in free if _box_of(ws, c)[0] < x < _box_of(ws, c)[2]
                  and _box_of(ws, c)[1] < y < _box_of(ws, c)[3]]
        assert len(inside) == 1, f"{path.name}: {r['name']} starts in no free cell ({x}, {y})"
        c = inside[0]
        x0, y0, x1, y1 = _box_of(ws, c)
        assert min(x - x0, x1 - x) >= START_BORDER * (x1 - x0) - 1e-4
        assert min(y - y0, y1 - y) >= START_BORDER * (y1 - y0) - 1e-4
        assert labels.get(c) != "d", f"{path.name}: {r['name']} starts in danger cell {c}"
        assert -math.pi <= r["heading"] < math.pi
        starts.append(c)
    assert len(set(starts)) == len(starts), f"{path.name}: two robots start in one cell {starts}"
    assert 1 <= len(starts) <= 8
    run = data["run"]
    assert run["laps"] == 1 and run["exclusive_cells"] is True and run["max_time"] <= 1200
    assert data["planning"]["forbid_collisions"] and data["planning"]["forbid_swaps"]
    planner = planner_for(exp, base_dir=path.parent)
    plan = planner.plan(planner.experiment_start(exp))
    # the plan's word satisfies the file's formula (independent evaluator)
    assert evaluate(data["spec"]["formula"], [set(x) for x in plan.word.prefix], [set(x) for x in plan.word.cycle])
    assert list(plan.team_suffix[0] if not plan.team_prefix else plan.team_prefix[0]) == starts


@pytest.fixture(scope="module")
def small_sample(tmp_path_factory):
    return generate(8, 5, tmp_path_factory.mktemp("scen5"))


@pytest.mark.slow
def test_small_sample_is_valid(small_sample) -> None:
    kinds = set()
    for p in small_sample:
        check_valid(p)
        kinds.add(read_toml(p, what="experiment file")["workspace"]["type"])
    assert kinds == {"grid", "cells"}


@pytest.mark.slow
def test_forty_scenarios_are_valid(tmp_path) -> None:
    paths = generate(40, 3, tmp_path)
    teams = 0
    for p in paths:
        check_valid(p)
        teams += len(read_toml(p, what="experiment file")["robots"]) > 1
    assert 0 < teams < 40


@pytest.mark.slow
def test_cli_round_trip(tmp_path, capsys) -> None:
    from hiercon_mj.api import load_experiment
    from hiercon_mj.cli import main

    assert main(["scenarios", "generate", "--n", "2", "--seed", "5", "--start", "3", "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("*.toml"))
    assert [f.name for f in files] == ["scen-s5-0003.toml", "scen-s5-0004.toml"]
    assert files[0].read_text(encoding="utf-8") == scenario(5, 3).text()
    exp = load_experiment(files[1])
    assert exp.name == "scen-s5-0004" and exp.run.laps == 1
    assert main(["scenarios", "generate", "--n", "0", "--out", str(tmp_path)]) == 2
    assert "`--n` must be an integer >= 1, got 0" in capsys.readouterr().err
