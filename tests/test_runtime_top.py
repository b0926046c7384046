"""The top layer without physics: completion, holds, deviations and replanning (hiercon_mj.runtime.top).

Cells of the 4 x 5 grid are 0.25 m boxes; expected depths and invariant-set membership are computed here
from the box geometry and the closed-form invariant set, not by the code under test.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hiercon_mj.errors import PlanningError
from hiercon_mj.experiments.config import load_experiment
from hiercon_mj.runtime.cells import CellIndex
from hiercon_mj.runtime.setup import build_components
from hiercon_mj.runtime.top import StopRunError, TopLayer

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def comps() -> Any:
    exp = load_experiment(ROOT / "experiments" / "thesis_ch7.toml")
    return build_components(exp, base_dir=ROOT / "experiments")


@dataclasses.dataclass
class FakeStack:
    name: str
    command: tuple[str, str]
    mid: np.ndarray
    est: np.ndarray
    cell_est: str | None
    effective: tuple[str, str] | None = None
    n: int = 0
    stray: str | None = None

    def __post_init__(self) -> None:
        if self.effective is None:
            self.effective = self.command


def _box_depth(xy: np.ndarray, lo: tuple[float, float], size: float) -> float:
    x, y = xy
    return min(x - lo[0], lo[0] + size - x, y - lo[1], lo[1] + size - y)


def _cell_box(ws: Any, name: str) -> tuple[tuple[float, float], float]:
    v = np.asarray(ws.cell(name).vertices)
    lo = v.min(axis=0)
    return (float(lo[0]), float(lo[1])), float(v.max(axis=0)[0] - lo[0])


def _top(comps: Any, names: tuple[str, ...], start: tuple[str, ...], *, exclusive: bool = False,
         planner: Any = None, max_replans: int = 5) -> TopLayer:
    return TopLayer(planner or comps.planner, comps.plan if len(names) == 1 else _FakePlan(names, start),
                    names, start, cells=CellIndex(comps.workspace, comps.sets), completion_margin=0.01,
                    exclusive_cells=exclusive, max_replans=max_replans, transition_timeout=30.0)


class _FakePlan:
    def __init__(self, names: tuple[str, ...], start: tuple[str, ...]) -> None:
        self.team_prefix = [start]
        self.team_suffix = [start]


def test_completion_needs_the_invariant_set_and_the_plant_margin_deep(comps: Any) -> None:
    ws = comps.workspace
    top = _top(comps, ("elisa1",), tuple(comps.start_cells))
    ci, cj = top.commands()["elisa1"]
    lo, size = _cell_box(ws, cj)
    centre = np.array([lo[0] + size / 2, lo[1] + size / 2])
    at_rest = np.array([*centre, 0.0, 0.0])  # rest at the centre of p_j ⊖ B_δ is in C_pj
    # the plant 1.5 m deep
    s = FakeStack("elisa1", (ci, cj), at_rest, np.array([*centre, 0.0]), cj)
    assert top.complete(s)
    # plant depth just below the margin (0.01 m): an independent point 9 mm from the cell's lower edge
    p = np.array([centre[0], lo[1] + 0.009])
    assert _box_depth(p, lo, size) == pytest.approx(0.009)
    s.est = np.array([*p, 0.0])
    assert not top.complete(s)
    p = np.array([centre[0], lo[1] + 0.0101])
    s.est = np.array([*p, 0.0])
    assert top.complete(s)
    # x_m moving fast out of the cell: not in C_pj, whatever the plant does
    s.est = np.array([*centre, 0.0])
    s.mid = np.array([*centre, 5.0, 0.0])
    assert not top.complete(s)


def test_advance_only_when_every_robot_has_completed(comps: Any) -> None:
    top = _top(comps, ("elisa1",), tuple(comps.start_cells))
    ci, cj = top.commands()["elisa1"]
    lo, size = _cell_box(comps.workspace, cj)
    c = np.array([lo[0] + size / 2, lo[1] + size / 2])
    s = FakeStack("elisa1", (ci, cj), np.array([*c, 0.0, 0.0]), np.array([*c, 0.0]), cj)
    s_far = FakeStack("elisa1", (ci, cj), np.array([*c, 0.0, 0.0]), np.array([lo[0] - 0.1, c[1], 0.0]), ci)
    assert top.advance_if_complete({"elisa1": s_far}) is None
    assert top.steps == 0
    commands, _lap = top.advance_if_complete({"elisa1": s})
    assert top.steps == 1 and commands["elisa1"][0] == cj


def test_holds_wait_for_an_occupied_cell_and_release_wait_cycles(comps: Any) -> None:
    names = ("a", "b")
    top = _top(comps, names, ("c11", "c12"), exclusive=True)
    z = np.zeros(4)
    # a wants b's cell; b is not going anywhere: a holds (a stay in its own cell), b keeps its command
    a = FakeStack("a", ("c11", "c12"), z, np.zeros(3), "c11")
    b = FakeStack("b", ("c12", "c13"), z, np.zeros(3), "c12")
    d = top.holds({"a": a, "b": b})
    assert d.effective == {"a": ("c11", "c11"), "b": ("c12", "c13")} and d.started == ("a",)
    assert not d.released and top.holds_started == 1
    # once a is holding, asking again does not count a new hold
    a.effective = ("c11", "c11")
    assert top.holds({"a": a, "b": b}).started == () and top.holds_started == 1
    # b left: a goes
    b.cell_est = "c13"
    assert top.holds({"a": a, "b": b}).effective["a"] == ("c11", "c12")
    # a swap (a -> b's cell, b -> a's cell): a wait cycle, released at once
    a2 = FakeStack("a", ("c11", "c12"), z, np.zeros(3), "c11")
    b2 = FakeStack("b", ("c12", "c11"), z, np.zeros(3), "c12")
    d = top.holds({"a": a2, "b": b2})
    assert d.released and d.effective == {"a": ("c11", "c12"), "b": ("c12", "c11")}
    # a robot already under way is never turned back
    moving = FakeStack("a", ("c11", "c12"), z, np.zeros(3), "c11", n=2)
    assert top.holds({"a": moving, "b": b}).effective["a"] == ("c11", "c12")


def test_holds_do_nothing_without_exclusive_cells(comps: Any) -> None:
    top = _top(comps, ("a", "b"), ("c11", "c12"), exclusive=False)
    z = np.zeros(4)
    a = FakeStack("a", ("c11", "c12"), z, np.zeros(3), "c11")
    b = FakeStack("b", ("c12", "c13"), z, np.zeros(3), "c12")
    assert top.holds({"a": a, "b": b}).effective == {"a": ("c11", "c12"), "b": ("c12", "c13")}


def test_deviations_report_and_clear_the_latched_stray(comps: Any) -> None:
    top = _top(comps, ("elisa1",), tuple(comps.start_cells))
    ci, cj = top.commands()["elisa1"]
    s = FakeStack("elisa1", (ci, cj), np.zeros(4), np.zeros(3), ci, stray="elisa1 entered c99 at t = 1.00 s")
    out = top.deviations({"elisa1": s})
    assert out == ["elisa1 entered c99 at t = 1.00 s"] and s.stray is None
    assert top.deviations({"elisa1": s}) == []
    s.cell_est = None  # now outside every cell: the message says so
    assert top.deviations({"elisa1": s}) == [f"elisa1 is in no cell (commanded {ci}->{cj})"]


class _Planner:
    automaton = None

    def __init__(self, fail: bool = False) -> None:
        self.fail = fail
        self.calls: list[tuple[Any, Any]] = []

    def plan(self, cells: Any, states: Any) -> Any:
        self.calls.append((cells, states))
        if self.fail:
            raise PlanningError("no accepting run from here (test)")
        return _FakePlan(("elisa1",), tuple(cells))

    def valuation(self, cells: Any) -> frozenset[str]:
        return frozenset()


def test_replan_from_the_estimated_cells(comps: Any) -> None:
    planner = _Planner()
    top = _top(comps, ("elisa1",), tuple(comps.start_cells), planner=planner)
    s = FakeStack("elisa1", ("c21", "c31"), np.zeros(4), np.zeros(3), "c13")
    new = top.replan(3.0, "test", {"elisa1": s})
    assert planner.calls == [(("c13",), None)]
    assert new.cells == ("c13",) and new.commands == {"elisa1": ("c13", "c13")} and top.replans == 1


def test_replan_names_the_robot_outside_the_workspace(comps: Any) -> None:
    top = _top(comps, ("elisa1",), tuple(comps.start_cells), planner=_Planner())
    s = FakeStack("elisa1", ("c21", "c31"), np.zeros(4), np.array([2.5, -0.4, 0.0]), None)
    seen: list[str] = []
    with pytest.raises(StopRunError) as err:
        top.replan(3.0, "elisa1 entered c22 at t = 2.00 s", {"elisa1": s}, on_failure=lambda e, c: seen.append(e))
    assert err.value.verdict == "no_plan"
    assert "elisa1 at (2.500, -0.400) m" in err.value.message and "outside the workspace" in err.value.message
    assert seen and "outside every cell" in seen[0]


def test_replan_failures_end_the_run(comps: Any) -> None:
    top = _top(comps, ("elisa1",), tuple(comps.start_cells), planner=_Planner(fail=True))
    s = FakeStack("elisa1", ("c21", "c31"), np.zeros(4), np.zeros(3), "c13")
    with pytest.raises(StopRunError) as err:
        top.replan(1.0, "test", {"elisa1": s})
    assert err.value.verdict == "no_plan" and "no accepting run" in err.value.message
    top = _top(comps, ("elisa1",), tuple(comps.start_cells), planner=_Planner(), max_replans=1)
    top.replan(1.0, "first", {"elisa1": s})
    with pytest.raises(StopRunError) as err:
        top.replan(2.0, "second", {"elisa1": s})
    assert err.value.verdict == "unrecoverable" and "more than 1 replans" in err.value.message


def test_stalled_after_the_transition_timeout(comps: Any) -> None:
    top = _top(comps, ("elisa1",), tuple(comps.start_cells))
    top.step_started = 10.0
    top.stalled(40.0)
    with pytest.raises(StopRunError) as err:
        top.stalled(40.5)
    assert err.value.verdict == "stalled"
