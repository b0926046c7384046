r"""The top layer at run time: plan execution in event time, completion, team holds, replanning.

The planner gives a lasso of team configurations; :class:`TopLayer` walks it (a
:class:`~hiercon_mj.runtime.executor.PlanExecutor`) and decides, at each middle-layer period boundary:

* **deviations** (:meth:`TopLayer.deviations`): a robot whose estimate entered a cell other than its
  command's c_i, c_j (latched by the loop at every estimator tick, acted on here) → replan;
* **completion** (:meth:`TopLayer.complete`): robot r has completed (c_i, c_j) when x_m ∈ C_pj (the 4-D
  invariant set) *and* the estimated plant position is inside p_j ⊖ B_m (L∞ depth ≥ m =
  ``run.completion_margin``, default δ). The team advances when every robot has completed;
* **holds** (:meth:`TopLayer.holds`): with ``run.exclusive_cells`` a robot whose next cell is still occupied
  (by another robot's estimate) stays in its cell until the occupant has left — decided when the move
  would start, never once under way; a cycle of robots all waiting on each other is released at once;
* **the start assumption** (``A1.start``, :mod:`hiercon_mj.tracking.start`): a robot's move (c_i ≠ c_j)
  does not start until the bottom layer's start condition holds for it (the plant at rest when x_m is, and
  the Lyapunov certificate within the tube); until then it stays in c_i (a *settle hold*), at most
  ``run.start_wait`` periods, after which the move starts and the monitor records the violation. The
  sample a move starts from is handed to the loop (:attr:`HoldDecision.starts`) for the monitor;
* **order holds** (``run.order_moves``): a step that moves several robots is realised one cell change at a
  time; a robot whose move, completed before the others', would give the automaton a letter it rejects
  from the history states waits until they have moved (so a mutual exclusion holds at every instant);
* **asynchronous execution** (``run.team_execution = "async"``): each robot walks its own cell sequence
  (:class:`~hiercon_mj.runtime.executor.AsyncPlanExecutor`) and waits only at the plan's coupling points
  (barriers, :func:`~hiercon_mj.planning.coupling.coupling_points`) and where another robot must pass a
  cell first (plan-time order of cell entries): such a robot is *precedence-held* in its cell. A plan whose
  coupling check fails runs in lock-step (the reason is kept in :attr:`TopLayer.couplings`). A replan
  starts from the team's actual cells wherever each robot is along its own sequence (the new plan's
  prefix begins there) and the automaton states of the realised, interleaved word; the new plan gets its
  own coupling check (lock-step while that plan lasts if it fails);
* **replanning** (:meth:`TopLayer.replan`): from the team's actual (estimated) cells and the Büchi states
  consistent with the history (the automaton is run on every change of the estimated team configuration,
  :meth:`TopLayer.observe_cells`). No plan → :class:`StopRunError` with verdict ``"no_plan"``.

It knows nothing of time-series, drivers or logs; it reads each robot's ``mid``, ``est``, ``command``,
``effective``, ``n`` and ``cell_est`` (a :class:`~hiercon_mj.runtime.stack.RobotStack` or any object with
those attributes) and can be tested without physics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from hiercon_mj.errors import PlanningError
from hiercon_mj.planning.coupling import Coupling, coupling_points
from hiercon_mj.runtime.executor import AsyncPlanExecutor, PlanExecutor, hold_decisions

#: values of ``run.team_execution``
TEAM_EXECUTION = ("lockstep", "async")

Transition = tuple[str, str]


class StopRunError(Exception):
    """The run must end now with ``verdict`` (``no_plan``, ``unrecoverable``, ``stalled``, ``timeout``)."""

    def __init__(self, verdict: str, message: str) -> None:
        super().__init__(message)
        self.verdict = verdict
        self.message = message


@dataclasses.dataclass(frozen=True)
class Replan:
    """A successful replan: the new plan, the cells it starts from, the new commands per robot."""

    plan: Any
    cells: tuple[str, ...]
    commands: dict[str, Transition]


@dataclasses.dataclass(frozen=True)
class HoldDecision:
    """Per robot the transition the middle layer is asked now (the command, or a stay), and whether a
    wait cycle was released this period."""

    effective: dict[str, Transition]
    started: tuple[str, ...]
    released: bool
    #: robot → the start sample of a move that starts now (``A1.start``; empty without a start condition)
    starts: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: robots held this period because their start condition does not hold yet
    settling: tuple[str, ...] = ()


class TopLayer:
    """Plan execution, completion, holds and replanning (see the module docstring).

    Args:
        planner: ``plan(cells, automaton_states) -> Plan``, ``valuation(cells)``, ``automaton`` (or None).
        plan: the initial plan.
        robots: robot names, in team order.
        start_cells: the team's start cells.
        cells: the :class:`~hiercon_mj.runtime.cells.CellIndex` (x_m ∈ C_p, depth of a point in a cell).
        completion_margin: m [m]: the plant must be this deep (L∞) in p_j to complete.
        exclusive_cells: hold robots whose next cell is occupied.
        max_replans: replans allowed before the run ends as ``"unrecoverable"``.
        transition_timeout: a plan step that takes longer [s] ends the run as ``"stalled"``.
        start: the bottom layer's :class:`~hiercon_mj.tracking.start.StartCondition` (``None``: no start
            samples are taken).
        enforce_start: hold a move until its start condition holds (False: moves start whenever the plan
            says, the behaviour before ``A1.start``; the samples are still taken for the monitor).
        start_wait: settle holds [periods] one move may take before it starts anyway.
        order_moves: hold a robot whose move, completed first, would give a letter the automaton rejects
            (:meth:`_order_holds`).
        team_execution: ``"lockstep"`` or ``"async"`` (module doc).
        formula: φ's text (the coupling check; None: lock-step).
        labels: cell → label (None: unlabelled); needed for ``"async"``.
    """

    def __init__(self, planner: Any, plan: Any, robots: Sequence[str], start_cells: Sequence[str], *,
                 cells: Any, completion_margin: float, exclusive_cells: bool, max_replans: int,
                 transition_timeout: float, start: Any = None, enforce_start: bool = True,
                 start_wait: int = 5, order_moves: bool = True, team_execution: str = "lockstep",
                 formula: str | None = None, labels: Mapping[str, str | None] | None = None) -> None:
        if team_execution not in TEAM_EXECUTION:
            raise ValueError(f"`team_execution` must be one of {list(TEAM_EXECUTION)}, got {team_execution!r}")
        if team_execution == "async" and labels is None:
            raise ValueError("team_execution = 'async' needs the cells' `labels`")
        self.planner = planner
        self.plan = plan
        self.robots = tuple(robots)
        self.cells = cells
        self.margin = float(completion_margin)
        self.exclusive = bool(exclusive_cells)
        self.max_replans = int(max_replans)
        self.transition_timeout = float(transition_timeout)
        self.start = start
        self.enforce_start = bool(enforce_start)
        self.start_wait = int(start_wait)
        self.settle_holds = 0  # periods some robot was held for its start condition
        self.order_moves = bool(order_moves)
        self.order_holds = 0  # robot-periods held so that the realised word keeps the automaton's run alive
        self.order_released = 0  # steps whose moves no order could serialise
        self.team_execution = team_execution
        self.formula = formula
        self.labels = dict(labels) if labels is not None else {}
        #: per plan of the run, its coupling (async requested) — the reason where lock-step was kept
        self.couplings: list[Coupling] = []
        self.precedence_holds = {"barrier": 0, "cell": 0}  # robot-periods a move was held by the precedences
        self.wait_periods = {"barrier": 0, "cell": 0}  # robot-periods a robot waited (a move or a stay)
        self.periods = 0
        self.busy_periods = {r: 0 for r in self.robots}  # periods each robot was executing a move
        self.executor = self._executor(plan, tuple(start_cells))
        self.automaton = getattr(planner, "automaton", None)
        self.history_states: set[int] = set()
        self.replans = 0
        self.holds_started = 0
        self.deadlocks_released = 0
        self.step_started = 0.0
        self._laps_before = 0
        self._steps_before = 0
        self._last_cells: tuple[str | None, ...] | None = None

    # -- bookkeeping ------------------------------------------------------------------------------------
    def _executor(self, plan: Any, start: tuple[str | None, ...]) -> PlanExecutor:
        """The executor of ``plan``: asynchronous when requested and the coupling check passes."""
        ex = PlanExecutor.from_plan(plan, self.robots, start)  # type: ignore[arg-type]
        if self.team_execution != "async":
            return ex
        cp = coupling_points(ex.prefix, ex.suffix, self.formula, self.labels)
        self.couplings.append(cp)
        if cp.mode != "async":
            return ex
        return AsyncPlanExecutor(ex.prefix, ex.suffix, self.robots, cp.barriers)

    @property
    def asynchronous(self) -> bool:
        """Whether the current plan runs asynchronously."""
        return isinstance(self.executor, AsyncPlanExecutor)

    def idle_fraction(self) -> dict[str, float]:
        """robot → the fraction of middle-layer periods it was not executing a move (held, staying, or
        waiting for the team after completing its move)."""
        n = max(self.periods, 1)
        return {r: 1.0 - b / n for r, b in self.busy_periods.items()}

    def account(self, stacks: Mapping[str, Any]) -> None:
        """Count this period: a robot is busy when its effective transition is a move it has not completed."""
        self.periods += 1
        ex = self.executor
        for s in stacks.values():
            if s.effective[0] != s.effective[1] and not self.complete(s):
                self.busy_periods[s.name] += 1
            elif isinstance(ex, AsyncPlanExecutor):
                why = ex.waits(s.name)
                if why is not None:
                    self.wait_periods[why] += 1

    @property
    def laps(self) -> int:
        """Laps completed over every plan of the run."""
        return self._laps_before + self.executor.laps

    @property
    def steps(self) -> int:
        """Plan steps completed over every plan of the run."""
        return self._steps_before + self.executor.steps_taken

    def commands(self) -> dict[str, Transition]:
        """robot → (c_i, c_j) of the current plan step."""
        return self.executor.commands()

    # -- automaton history ------------------------------------------------------------------------------
    def observe_cells(self, cells: tuple[str | None, ...]) -> None:
        """The estimated team configuration changed: run the automaton on its valuation (from the initial
        state on the first call). A configuration with a robot outside every cell is not a letter."""
        first = self._last_cells is None
        if cells == self._last_cells:
            return
        self._last_cells = cells
        aut = self.automaton
        if aut is None or any(c is None for c in cells):
            if first:
                self.history_states = set()
            return
        start = {aut.initial} if first else self.history_states
        self.history_states = set(aut.step(start, self.planner.valuation(cells)))

    # -- decisions at a period boundary -------------------------------------------------------------------
    def deviations(self, stacks: Mapping[str, Any]) -> list[str]:
        """Why the team must replan now (empty: it need not): the latched strays, and robots whose estimate
        is outside their command's cells now. Clears the latches."""
        out = []
        for s in stacks.values():
            here = s.cell_est
            if s.stray is not None:
                now = "" if here in s.command else f"; now in {here or 'no cell'}"
                out.append(s.stray + now)
            elif here not in s.command:
                out.append(f"{s.name} is in {here or 'no cell'} (commanded {s.command[0]}->{s.command[1]})")
            s.stray = None
        return out

    def complete(self, stack: Any) -> bool:
        """Whether ``stack`` has completed its command: x_m ∈ C_pj and the estimate ≥ m deep in p_j."""
        return self._deep_in(stack, stack.command[1])

    def advance_if_complete(self, stacks: Mapping[str, Any]) -> tuple[dict[str, Transition], bool] | None:
        """Advance the plan when every robot has completed: ``(new commands, lap completed)``, else None."""
        if not all(self.complete(s) for s in stacks.values()):
            return None
        lap = self.executor.advance()
        return self.executor.commands(), lap

    def advance_async(self, stacks: Mapping[str, Any]) -> tuple[dict[str, Transition], bool, bool]:
        """Asynchronous execution: advance every robot that completed its step (a stay completes at once
        when the robot may start it and is deep in its cell; a robot may pass several stays).

        Returns:
            ``(robot → new command, the team's furthest-behind step advanced, a lap completed)``.
        """
        ex = self.executor
        if not isinstance(ex, AsyncPlanExecutor):
            raise TypeError("advance_async needs an asynchronous plan (use advance_if_complete)")
        changed: dict[str, Transition] = {}
        team_step = lap = False
        progress = True
        while progress:
            progress = False
            for name in self.robots:
                s = stacks[name]
                src, dst = ex.command(name)
                if src == dst:
                    if ex.waits(name) is not None or not self._deep_in(s, src):
                        continue
                elif name in changed or s.holding or not self.complete(s):
                    continue  # a move completes once it was under way
                step, lapped = ex.advance_robot(name)
                changed[name] = ex.command(name)
                team_step |= step
                lap |= lapped
                progress = True
        return changed, team_step, lap

    def _deep_in(self, stack: Any, cell: str) -> bool:
        """x_m ∈ C_p of ``cell`` and the estimate ≥ m deep in it (the completion test, for any cell)."""
        return self.cells.in_invariant(cell, stack.mid) and self.cells.depth(stack.est[:2], cell) >= self.margin - 1e-12

    def holds(self, stacks: Mapping[str, Any], t: float = 0.0) -> HoldDecision:
        """The transition each robot's middle layer is asked now: mutual exclusion (``run.exclusive_cells``),
        then the start assumption (a move whose start condition does not hold yet stays in c_i)."""
        eff = {s.name: s.effective for s in stacks.values()}
        hold: set[str] = set()
        released: set[str] = set()
        if self.exclusive and len(stacks) > 1:
            moving = {s.name for s in stacks.values() if s.effective == s.command and s.n > 0}
            hold, released = hold_decisions({s.name: s.command for s in stacks.values()},
                                            {s.name: s.cell_est for s in stacks.values()}, moving)
            if released:
                self.deadlocks_released += 1
        ex = self.executor
        if isinstance(ex, AsyncPlanExecutor):
            for s in stacks.values():
                if s.command[0] == s.command[1] or (s.effective == s.command and s.n > 0):
                    continue  # a stay, or a move under way: never turned back
                why = ex.waits(s.name)
                if why is not None and s.name not in released:
                    hold.add(s.name)
                    self.precedence_holds[why] += 1
        hold |= self._order_holds(stacks, hold)
        starts: dict[str, Any] = {}
        settling = []
        for s in stacks.values() if self.start is not None else ():
            if s.name in hold or s.command[0] == s.command[1]:
                continue
            if s.effective == s.command and s.n > 0:
                continue  # the move is under way: never turned back
            sample = s.start_sample(t)
            if not self.enforce_start or self.start.ready(sample) or s.settle_periods >= self.start_wait:
                starts[s.name] = sample
                s.settle_periods = 0
            else:
                settling.append(s.name)
                s.settle_periods += 1
                self.settle_holds += 1
        started = []
        for s in stacks.values():
            if s.name in hold or s.name in settling:
                stay = (s.command[0], s.command[0])
                if s.effective != stay and s.name in hold:
                    self.holds_started += 1
                    started.append(s.name)
                eff[s.name] = stay
            else:
                eff[s.name] = s.command
        return HoldDecision(eff, tuple(started), bool(released), starts, tuple(settling))

    def _order_holds(self, stacks: Mapping[str, Any], hold: set[str]) -> set[str]:
        """Robots whose move would, if it completed before the others' moves of this step, give the team a
        letter the automaton rejects from the history states (the plan's step changes several robots' cells
        at once; the realised word interleaves them). Such a robot waits until the others have moved, so
        ``G !(a_1 & a_2)`` holds at every instant, not only at step boundaries. When every robot about to
        move would wait and none is under way (no order works), none waits (``order_released``)."""
        aut = self.automaton
        if not self.order_moves or aut is None or len(stacks) < 2 or not self.history_states:
            return set()
        here = {s.name: s.cell_est for s in stacks.values()}
        if any(c is None for c in here.values()):
            return set()
        starting, wait, under_way = [], set(), False
        for s in stacks.values():
            if s.command[0] != s.command[1] and s.effective == s.command and s.n > 0:
                under_way = True  # its move will change the letter: a waiting robot may go after it
                continue
            if s.name in hold or s.command[0] == s.command[1]:
                continue
            starting.append(s.name)
            trial = tuple(s.command[1] if n == s.name else here[n] for n in self.robots)
            if not aut.step(self.history_states, self.planner.valuation(trial)):
                wait.add(s.name)
        if wait and len(wait) == len(starting) and not under_way:
            self.order_released += 1
            return set()
        self.order_holds += len(wait)
        return wait

    def stalled(self, t: float) -> None:
        """Raise :class:`StopRunError` (``"stalled"``) when the current plan step has taken too long."""
        if t - self.step_started > self.transition_timeout:
            raise StopRunError("stalled", f"plan step {self.steps} did not complete within "
                          f"{self.transition_timeout:g} s (at t = {t:.2f} s)")

    def replan(self, t: float, reason: str, stacks: Mapping[str, Any],
               on_failure: Callable[[str, tuple[str | None, ...]], None] | None = None) -> Replan:
        """A new plan from the team's estimated cells and the automaton history.

        ``on_failure(error, cells)`` is called before :class:`StopRunError` is raised (the loop logs it).

        Raises:
            StopRunError: ``"unrecoverable"`` past ``max_replans``; ``"no_plan"`` when a robot is outside every
                cell (named, with its position) or the planner finds no accepting run from here.
        """
        self.replans += 1
        cells = tuple(stacks[n].cell_est for n in self.robots)
        if self.replans > self.max_replans:
            err = f"more than {self.max_replans} replans"
            if on_failure:
                on_failure(err, cells)
            raise StopRunError("unrecoverable", f"{err} (last: {reason})")
        outside = [n for n, c in zip(self.robots, cells, strict=True) if c is None]
        if outside:
            where = ", ".join(f"{n} at ({float(stacks[n].est[0]):.3f}, {float(stacks[n].est[1]):.3f}) m"
                              for n in outside)
            err = f"outside every cell: {where}"
            if on_failure:
                on_failure(err, cells)
            raise StopRunError("no_plan", f"cannot replan at t = {t:.2f} s: a robot is outside the workspace "
                          f"({where}); trigger: {reason}")
        try:
            plan = self.planner.plan(cells, set(self.history_states) if self.automaton is not None else None)
        except PlanningError as exc:
            if on_failure:
                on_failure(str(exc), cells)
            # the trigger first: it is the cause (e.g. a robot entered a forbidden cell); the planner says why
            # no accepting run is left from the current cells and automaton states
            raise StopRunError("no_plan",
                               f"no plan at t = {t:.2f} s after {reason}; from cells {cells}: {exc}") from None
        self._laps_before += self.executor.laps
        self._steps_before += self.executor.steps_taken
        self.plan = plan
        self.executor = self._executor(plan, cells)
        return Replan(plan, cells, self.executor.commands())  # type: ignore[arg-type]
