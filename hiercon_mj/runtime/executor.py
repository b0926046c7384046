"""Event-time execution of a team plan: which transition each robot is commanded, and when to advance.

The plan is a lasso of team configurations ``prefix · suffix^ω`` (``Plan.team_prefix`` starts with the
team's start cells). The executor holds the index ``k`` of the configuration the team is at; the command of
robot r is ``(seq[k][r], seq[next(k)][r])`` (equal cells: a stay). The team advances to ``next(k)`` only when
every robot has completed its transition (event time, thesis section 5-2-1); one *lap* is one pass through
the suffix, counted when the team arrives at the suffix's last configuration.

The completion test itself (mid-level state in C_pj and plant deep enough in p_j) lives in the hierarchy;
this class is pure bookkeeping and has no notion of time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any


class PlanExecutor:
    """Walks the lasso of team configurations of one plan.

    Args:
        team_prefix: ``[(cell of robot 1, cell of robot 2, ...), ...]``, starting at the start cells.
        team_suffix: the cycle (non-empty); after its last configuration the team goes to its first.
        robots: robot names, in the order of the tuples.

    Raises:
        ValueError: an empty suffix, or a configuration whose length differs from ``len(robots)``.
    """

    def __init__(self, team_prefix: Sequence[Sequence[str]], team_suffix: Sequence[Sequence[str]],
                 robots: Sequence[str]) -> None:
        self.robots = tuple(robots)
        self.prefix = [tuple(c) for c in team_prefix]
        self.suffix = [tuple(c) for c in team_suffix]
        if not self.suffix:
            raise ValueError("a plan needs a non-empty suffix (the cycle)")
        for c in self.prefix + self.suffix:
            if len(c) != len(self.robots):
                raise ValueError(f"team configuration {c!r} has {len(c)} cells for {len(self.robots)} robots")
        self.seq = self.prefix + self.suffix
        self.index = 0
        self.laps = 0
        self.steps_taken = 0

    @classmethod
    def from_plan(cls, plan: Any, robots: Sequence[str], start: Sequence[str] | None = None) -> PlanExecutor:
        """From a :class:`hiercon_mj.planning.Plan`; prepends ``start`` if the prefix does not begin there."""
        prefix = [tuple(c) for c in plan.team_prefix]
        suffix = [tuple(c) for c in plan.team_suffix]
        if start is not None:
            st = tuple(start)
            first = prefix[0] if prefix else suffix[0]
            if first != st:
                prefix = [st, *prefix]
        return cls(prefix, suffix, robots)

    def next_index(self, k: int | None = None) -> int:
        """Index after ``k`` (default: the current one); from the suffix's end back to its start."""
        k = self.index if k is None else k
        return k + 1 if k + 1 < len(self.seq) else len(self.prefix)

    @property
    def current(self) -> tuple[str, ...]:
        """The configuration the team is at (the source cells of the current commands)."""
        return self.seq[self.index]

    @property
    def target(self) -> tuple[str, ...]:
        """The configuration the team is moving to."""
        return self.seq[self.next_index()]

    def commands(self) -> dict[str, tuple[str, str]]:
        """robot → (source cell, target cell) of the current step."""
        return {r: (a, b) for r, a, b in zip(self.robots, self.current, self.target, strict=True)}

    @property
    def phase(self) -> str:
        """``"prefix"`` or ``"suffix"`` (where the current configuration lies)."""
        return "prefix" if self.index < len(self.prefix) else "suffix"

    def advance(self) -> bool:
        """Move to the next configuration; returns ``True`` when this arrival completes a lap."""
        self.index = self.next_index()
        self.steps_taken += 1
        if self.index == len(self.seq) - 1:
            self.laps += 1
            return True
        return False

    def remaining_cycle(self) -> list[tuple[str, ...]]:
        """Configurations still to come before the suffix restarts (excluding the current one)."""
        if self.index == len(self.seq) - 1:
            return []
        return self.seq[self.index + 1:]


def hold_decisions(
    commands: Mapping[str, tuple[str, str]],
    cells: Mapping[str, str | None],
    moving: set[str] | frozenset[str] = frozenset(),
) -> tuple[set[str], set[str]]:
    """Team mutual exclusion at one period: which robots hold in their cell, which wait-cycles are released.

    A robot holds when its command moves it (c_i ≠ c_j) into a cell another robot currently occupies
    (``cells``: robot → its estimated cell), unless it is already ``moving`` (it is never turned back).
    Robots that wait on each other in a cycle (a waits for b's cell, b for a's...) can never resolve by
    waiting: they are released together.

    Returns:
        ``(hold, released)``: the robots to hold, and the robots released from a wait cycle.
    """
    occupied = {c: r for r, c in cells.items() if c is not None}
    waiting: dict[str, str] = {}
    for robot, (ci, cj) in commands.items():
        if robot in moving:
            continue
        occ = occupied.get(cj)
        if ci != cj and occ is not None and occ != robot:
            waiting[robot] = occ
    released: set[str] = set()
    for start in list(waiting):
        seen = [start]
        cur = waiting.get(start)
        while cur is not None and cur not in seen:
            seen.append(cur)
            cur = waiting.get(cur)
        if cur is not None:
            released.update(seen[seen.index(cur):])
    return set(waiting) - released, released


class AsyncPlanExecutor(PlanExecutor):
    """Asynchronous execution of one plan: every robot walks its own cell sequence (see
    :mod:`hiercon_mj.planning.coupling` for the barriers and the condition under which φ still holds).

    Robot r has its own step counter ``c_r`` (steps completed since the plan's start); its command is
    ``(cell(r, c_r), cell(r, c_r + 1))`` with ``cell(r, j)`` robot r's cell in the configuration ``j``
    steps along the lasso. r may start its step ``j = c_r`` (:meth:`waits` is None) when

    * **barrier**: ``j``'s plan index is a barrier → every robot has completed ``j`` steps (``min c = j``);
    * **cell order**: the step enters X = ``cell(r, j + 1)`` ≠ ``cell(r, j)`` → no other robot q that is
      behind (``c_q < j``) is in X at any plan time in ``[c_q, j]`` (q is in X now, or will be before r's
      plan time). Robots enter a cell in plan-time order, so a robot never enters a cell another occupies
      or is entering (a robot that is behind has priority); a robot at the same step that is in X leaves it
      in this step (the plan has no two robots in one cell), and the exclusion holds
      (:func:`hold_decisions`) keep r out until it has, releasing a rotation as in lock-step. The robot
      furthest behind is never precedence-held, so the team cannot deadlock on these waits.

    The team attributes of :class:`PlanExecutor` describe the robot furthest behind: :attr:`index` is the
    plan index of ``min c``, :attr:`steps_taken` is ``min c``, and a lap is counted when ``min c`` arrives at
    the suffix's last configuration (a barrier, so the whole team is there).

    Args:
        team_prefix, team_suffix, robots: as :class:`PlanExecutor`.
        barriers: plan indices where the team synchronises (0 and the last index are added).
    """

    def __init__(self, team_prefix: Sequence[Sequence[str]], team_suffix: Sequence[Sequence[str]],
                 robots: Sequence[str], barriers: set[int] | frozenset[int]) -> None:
        super().__init__(team_prefix, team_suffix, robots)
        bad = sorted(b for b in barriers if not 0 <= b < len(self.seq))
        if bad:
            raise ValueError(f"barriers {bad} are not plan indices 0..{len(self.seq) - 1}")
        self.barriers = frozenset(barriers) | {0, len(self.seq) - 1}
        self.counters = {r: 0 for r in self.robots}
        self._col = {r: i for i, r in enumerate(self.robots)}

    @classmethod
    def from_plan_async(cls, plan: Any, robots: Sequence[str], start: Sequence[str] | None,
                        barriers: set[int] | frozenset[int]) -> AsyncPlanExecutor:
        """As :meth:`PlanExecutor.from_plan`, with the coupling's barriers (indices of the same sequence)."""
        base = PlanExecutor.from_plan(plan, robots, start)
        return cls(base.prefix, base.suffix, robots, barriers)

    def position(self, j: int) -> int:
        """Plan index after ``j`` steps from the start."""
        n = len(self.seq)
        p = len(self.prefix)
        return j if j < n else p + (j - p) % (n - p)

    def cell(self, robot: str, j: int) -> str:
        """Robot's cell ``j`` steps along the lasso."""
        return self.seq[self.position(j)][self._col[robot]]

    def command(self, robot: str) -> tuple[str, str]:
        """(source, target) of the robot's current step."""
        j = self.counters[robot]
        return self.cell(robot, j), self.cell(robot, j + 1)

    def commands(self) -> dict[str, tuple[str, str]]:
        return {r: self.command(r) for r in self.robots}

    def waits(self, robot: str) -> str | None:
        """Why ``robot`` may not start its current step now (``"barrier"`` or ``"cell"``), None if it may."""
        j = self.counters[robot]
        if self.position(j) in self.barriers and min(self.counters.values()) < j:
            return "barrier"
        src, dst = self.command(robot)
        if src == dst:
            return None
        for q, cq in self.counters.items():
            # a robot at the same step that is in dst now leaves it in this step: the exclusion holds
            # (hold_decisions) keep this robot out until it has, as in lock-step
            if q != robot and cq < j and any(self.cell(q, i) == dst for i in range(cq, j + 1)):
                return "cell"
        return None

    def advance_robot(self, robot: str) -> tuple[bool, bool]:
        """``robot`` completed its step: ``(the team's furthest-behind step advanced, a lap completed)``."""
        low = min(self.counters.values())
        self.counters[robot] += 1
        new_low = min(self.counters.values())
        lap = False
        for j in range(low + 1, new_low + 1):
            self.index = self.position(j)
            self.steps_taken += 1
            if self.index == len(self.seq) - 1:
                self.laps += 1
                lap = True
        return new_low > low, lap

    def advance(self) -> bool:
        """Not used asynchronously: robots advance one by one (:meth:`advance_robot`)."""
        raise TypeError("AsyncPlanExecutor advances per robot: use advance_robot(robot)")
