"""Coupling points of asynchronous team execution (issue 31): which plan indices must be barriers, and the
asynchronous executor's precedences (barriers, plan-time order of cell entries) without physics.

The expected barriers are derived by hand from the plans below (each docstring gives the argument); the
violating interleavings are confirmed with the project's word evaluator (Spot, an independent path from the
coupling module's automaton product). The random executions check mutual exclusion at every instant and
the absence of deadlock on plans with following robots.
"""

from __future__ import annotations

import random

import pytest

from hiercon_mj.planning.coupling import coupling_points
from hiercon_mj.runtime.executor import AsyncPlanExecutor, hold_decisions
from hiercon_mj.spec import evaluate

# Two corridors: robot 1 on p - q - A, robot 2 on r - s - B; A and B are labelled a.
LABELS = {"p": None, "q": None, "A": "a", "r": None, "s": None, "B": "a"}
# meet: both go out to their a-cell at the same step and back.  Indices 0 .. 4, the suffix is 1 .. 4.
MEET_PREFIX = [("p", "r")]
MEET_SUFFIX = [("q", "s"), ("A", "B"), ("q", "s"), ("p", "r")]


def _val(cfg: tuple[str, ...]) -> frozenset[str]:
    """Valuation of a configuration over LABELS: a_i for robot i in an a-cell, and the team-level a."""
    out = set()
    for i, c in enumerate(cfg):
        if LABELS[c]:
            out |= {LABELS[c], f"{LABELS[c]}_{i + 1}"}
    return frozenset(out)


def test_meet_keeps_the_joint_configuration_as_its_only_inner_barrier() -> None:
    """G F (a_1 & a_2): the plan's only letter with a_1 & a_2 is index 2. Without a barrier there, robot 1
    may reach A and leave it before robot 2 reaches B on every lap (a word that violates φ, evaluated
    below); with barriers {0, 2, 4} each segment ends in a joint configuration, so every interleaving
    passes (A, B) jointly once per lap. Indices 1 and 3 are not needed."""
    phi = "G F (a_1 & a_2)"
    cp = coupling_points(MEET_PREFIX, MEET_SUFFIX, phi, LABELS)
    assert cp.mode == "async", cp.reason
    assert cp.barriers == {0, 2, 4}
    assert cp.stutter_invariant is True
    # the interleaving that the barrier at 2 forbids: robot 1 goes out and back before robot 2 moves
    lap = [("q", "r"), ("A", "r"), ("q", "r"), ("q", "s"), ("q", "B"), ("q", "s"), ("p", "r")]
    assert not evaluate(phi, [_val(("p", "r"))], [_val(c) for c in lap])
    # the plan itself (lock-step, no interleaving) satisfies φ
    assert evaluate(phi, [_val(c) for c in MEET_PREFIX], [_val(c) for c in MEET_SUFFIX])


def test_team_level_proposition_needs_no_inner_barrier() -> None:
    """G F a (some robot in an a-cell): every interleaving of a lap passes robot 1 through A, so no robot
    needs to wait for another: barriers only at the start and the lap's end (always kept)."""
    cp = coupling_points(MEET_PREFIX, MEET_SUFFIX, "G F a", LABELS)
    assert cp.mode == "async", cp.reason
    assert cp.barriers == {0, 4}


def test_mutex_of_visits_at_different_steps_needs_a_barrier_between_them() -> None:
    """G !(a_1 & a_2) & G F a_1 & G F a_2 with robot 1 in A at index 1 and robot 2 in B at index 3 (never
    together in the plan). Asynchronously robot 2 could reach B while robot 1 still is in A; the barrier at
    2 separates the visits (segment 0→2 only robot 1 is ever in a, segment 2→4 only robot 2, and the
    wrap-around 4→1→2 only robot 1). Expected: {0, 2, 4}."""
    phi = "G !(a_1 & a_2) & G F a_1 & G F a_2"
    prefix = [("p", "r")]
    suffix = [("A", "r"), ("p", "r"), ("p", "B"), ("p", "r")]
    cp = coupling_points(prefix, suffix, phi, LABELS)
    assert cp.mode == "async", cp.reason
    assert cp.barriers == {0, 2, 4}
    assert not evaluate(phi, [], [_val(("A", "B"))])  # the letter the barrier keeps out violates φ


def test_a_step_whose_interleaving_violates_phi_falls_back_to_lockstep() -> None:
    """One step takes robot 1 out of A while robot 2 enters B: if robot 2's move completes first the team
    is in (A, B), violating G !(a_1 & a_2), whatever the barriers (a barrier is between steps, not inside
    one) — lock-step, with the reason."""
    phi = "G !(a_1 & a_2) & G F a_1 & G F a_2"
    cp = coupling_points([("A", "s")], [("q", "B"), ("A", "s")], phi, LABELS)
    assert cp.mode == "lockstep"
    assert "every step" in cp.reason
    assert cp.barriers == {0, 1, 2}
    assert not evaluate(phi, [_val(("A", "s"))], [_val(("A", "B"))])


def test_lockstep_reasons_and_bad_input() -> None:
    x = coupling_points(MEET_PREFIX, MEET_SUFFIX, "G F (a_1 & X a_2)", LABELS)
    assert x.mode == "lockstep" and x.stutter_invariant is False and "stutter" in x.reason
    one = coupling_points([("p",)], [("q",), ("p",)], "G F a_1", LABELS)
    assert one.mode == "lockstep" and "one robot" in one.reason
    hoa = coupling_points(MEET_PREFIX, MEET_SUFFIX, None, LABELS)
    assert hoa.mode == "lockstep" and "no formula" in hoa.reason
    with pytest.raises(ValueError, match=r"cells \['Z'\]"):
        coupling_points([("p", "Z")], [("q", "s")], "G F a_1", LABELS)
    with pytest.raises(ValueError, match="non-empty suffix"):
        coupling_points(MEET_PREFIX, [], "G F a_1", LABELS)


# -- the executor's precedences ------------------------------------------------------------------------


def test_executor_positions_barrier_and_cell_waits() -> None:
    ex = AsyncPlanExecutor(MEET_PREFIX, MEET_SUFFIX, ("r1", "r2"), {2})
    assert ex.barriers == {0, 2, 4}  # the start and the lap's end are always added
    assert [ex.position(j) for j in range(9)] == [0, 1, 2, 3, 4, 1, 2, 3, 4]
    assert ex.commands() == {"r1": ("p", "q"), "r2": ("r", "s")}
    assert ex.waits("r1") is None and ex.waits("r2") is None
    ex.advance_robot("r1")  # r1 at index 1: its move q -> A may start (1 is not a barrier)
    assert ex.waits("r1") is None and ex.index == 0
    ex.advance_robot("r1")  # r1 in A at the barrier 2: waits until r2 is there too
    assert ex.waits("r1") == "barrier" and ex.command("r1") == ("A", "q")
    assert ex.advance_robot("r2") == (True, False) and ex.index == 1
    assert ex.waits("r1") == "barrier"  # r2 is one step short of the barrier
    ex.advance_robot("r2")
    assert ex.waits("r1") is None and ex.index == 2
    with pytest.raises(ValueError, match=r"barriers \[7\]"):
        AsyncPlanExecutor(MEET_PREFIX, MEET_SUFFIX, ("r1", "r2"), {7})
    with pytest.raises(TypeError, match="advance_robot"):
        ex.advance()


# Three robots following each other round a ring of six cells (each enters the cell its predecessor leaves
# in the same step), and a fourth plan with a robot that stays while the others pass it.
RING = [f"k{i}" for i in range(6)]
RING_SUFFIX = [tuple(RING[(k + 2 * i) % 6] for i in range(3)) for k in range(1, 7)]
RING_PREFIX = [tuple(RING[(2 * i) % 6] for i in range(3))]
PASS_PREFIX = [("k0", "k2", "k4")]
PASS_SUFFIX = [("k1", "k3", "k4"), ("k2", "k3", "k5"), ("k3", "k4", "k0"), ("k2", "k3", "k5"), ("k1", "k2", "k4"),
               ("k0", "k2", "k4")]


def _simulate(prefix, suffix, barriers, seed: int, events: int = 3000) -> tuple[int, list[tuple]]:
    """Random asynchronous execution of the executor's rules with the loop's exclusion holds: a move has two
    phases (estimate in c_i, then in c_j) and completes; each event lets one random robot act. Returns
    (laps, violations of mutual exclusion)."""
    rng = random.Random(seed)
    robots = tuple(f"r{i}" for i in range(len(prefix[0])))
    ex = AsyncPlanExecutor(prefix, suffix, robots, barriers)
    phase = {r: 0 for r in robots}  # 0: not moving, 1: moving, estimate in c_i, 2: estimate in c_j
    bad = []
    for _ in range(events):
        cells = {r: (ex.command(r)[1] if phase[r] == 2 else ex.command(r)[0]) for r in robots}
        entering = {r: ex.command(r)[1] for r in robots if phase[r] == 1}
        moving = {r for r in robots if phase[r]}
        hold, _released = hold_decisions(ex.commands(), cells, moving)
        r = rng.choice(robots)
        src, dst = ex.command(r)
        if phase[r] == 0:
            if ex.waits(r) is not None or (src != dst and r in hold):
                continue
            if src == dst:
                ex.advance_robot(r)
                continue
            if any(q != r and e == dst for q, e in entering.items()):
                bad.append(("entering", r, dst, dict(ex.counters)))
            phase[r] = 1
        elif phase[r] == 1:
            if any(q != r and c == dst for q, c in cells.items()):
                bad.append(("occupied", r, dst, dict(ex.counters)))
            phase[r] = 2
        else:
            phase[r] = 0
            ex.advance_robot(r)
    return ex.laps, bad


@pytest.mark.parametrize("plan", ["ring", "pass"])
@pytest.mark.parametrize("seed", range(6))
def test_random_asynchronous_executions_keep_cells_exclusive_and_progress(plan: str, seed: int) -> None:
    prefix, suffix = (RING_PREFIX, RING_SUFFIX) if plan == "ring" else (PASS_PREFIX, PASS_SUFFIX)
    for c in prefix + suffix:  # the plans themselves are collision-free
        assert len(set(c)) == len(c)
    laps, bad = _simulate(prefix, suffix, set(), seed)
    assert bad == []
    assert laps >= 20  # ~3000 events, ≤ 6 robot-steps × 3 events per lap each: no deadlock, steady progress
