"""Event-time plan execution: commands, advancing, lap counting, the start prepended."""

from __future__ import annotations

import types

import pytest

from hiercon_mj.runtime.executor import PlanExecutor


def test_commands_advance_and_laps() -> None:
    ex = PlanExecutor([("a",), ("b",)], [("c",), ("d",), ("b",)], ["r"])
    assert ex.commands() == {"r": ("a", "b")} and ex.phase == "prefix"
    laps = [ex.advance() for _ in range(8)]
    # a b | c d b | c d b ... : the lap ends on arriving at the suffix's last configuration
    assert [ex.seq[i][0] for i in range(len(ex.seq))] == ["a", "b", "c", "d", "b"]
    assert laps == [False, False, False, True, False, False, True, False]
    assert ex.laps == 2 and ex.steps_taken == 8
    assert ex.commands() == {"r": ("c", "d")} and ex.phase == "suffix"
    assert ex.remaining_cycle() == [("d",), ("b",)]


def test_team_and_validation() -> None:
    ex = PlanExecutor([], [("a", "x"), ("b", "x")], ["r1", "r2"])
    assert ex.commands() == {"r1": ("a", "b"), "r2": ("x", "x")}
    assert ex.advance() is True  # arriving at the last suffix configuration
    assert ex.commands() == {"r1": ("b", "a"), "r2": ("x", "x")}
    with pytest.raises(ValueError, match="non-empty suffix"):
        PlanExecutor([("a",)], [], ["r"])
    with pytest.raises(ValueError, match="has 1 cells for 2 robots"):
        PlanExecutor([("a",)], [("b",)], ["r1", "r2"])


def test_from_plan_prepends_the_start_when_needed() -> None:
    plan = types.SimpleNamespace(team_prefix=[("b",)], team_suffix=[("c",)])
    assert PlanExecutor.from_plan(plan, ["r"], ("a",)).seq == [("a",), ("b",), ("c",)]
    assert PlanExecutor.from_plan(plan, ["r"], ("b",)).seq == [("b",), ("c",)]


def test_hold_decisions() -> None:
    from hiercon_mj.runtime.executor import hold_decisions

    # a follows b into b's cell: a holds until b has left; b moves on
    cmds = {"a": ("c1", "c2"), "b": ("c2", "c3")}
    assert hold_decisions(cmds, {"a": "c1", "b": "c2"}) == ({"a"}, set())
    assert hold_decisions(cmds, {"a": "c1", "b": "c3"}) == (set(), set())
    # a robot already under way is never turned back
    assert hold_decisions(cmds, {"a": "c1", "b": "c2"}, {"a"}) == (set(), set())
    # a rotation a -> b's cell, b -> c's cell, c -> a's cell cannot resolve by waiting: all released
    rot = {"a": ("c1", "c2"), "b": ("c2", "c3"), "c": ("c3", "c1")}
    assert hold_decisions(rot, {"a": "c1", "b": "c2", "c": "c3"}) == (set(), {"a", "b", "c"})
    # a chain into a cycle: d waits on a (in the cycle) and keeps waiting; the cycle is released
    chain = {**rot, "d": ("c4", "c1")}
    assert hold_decisions(chain, {"a": "c1", "b": "c2", "c": "c3", "d": "c4"}) == ({"d"}, {"a", "b", "c"})
    # stays never hold
    assert hold_decisions({"a": ("c1", "c1"), "b": ("c1", "c2")}, {"a": "c1", "b": "c1"}) == (set(), set())
