r"""The hierarchy at run time: the thesis's block diagram as a loop, against any driver.

One loop, ticking at the estimator period Δ, for one robot or a team, against any
:class:`~hiercon_mj.drivers.base.Driver` (it never knows which). Each tick asks, in the order of the
block diagram in the README::

    obs = driver.observe();  x̂ = estimator.update(obs)              sense        (every Δ)
    top layer: deviations → replan; completions → advance; holds    top          (every T, event time)
    each robot's stack: x_m ← model; mpc.step(x_m, (c_i, c_j), n)   middle       (every T)
    each robot's stack: ref = reference(t); tracker → wheels        bottom       (every tracker period)
    driver.command(wheels);  driver.wait_until(t + Δ)

The collaborators: :class:`~hiercon_mj.runtime.top.TopLayer` (plan execution, completion, holds,
replanning from the automaton history), one :class:`~hiercon_mj.runtime.stack.RobotStack` per robot (x_m,
MPC, reference, tracker, wheel map), :class:`~hiercon_mj.runtime.cells.CellIndex` (which cell a point is
in) and the observers (:mod:`hiercon_mj.runtime.observers`: recording, the MCAP log, live contract events,
status lines), which the loop notifies and which hold every line of recording and logging.

Recovery: a robot whose estimate enters a cell other than its command's c_i, c_j (latched at every
estimator tick, acted on at the next period boundary), or an infeasible MPC, triggers a replan from the
team's estimated cells and the Büchi states consistent with the history. From the stray on, the robot
brakes (``run.brake_on_stray``: its reference rests at the estimate) instead of chasing the stale
reference across cells until the boundary. x_m is kept where it is valid for the new plan (in C_p of the
robot's actual cell), else re-initialised by :meth:`~hiercon_mj.runtime.cells.CellIndex.reinit_state`:
the estimate projected ``run.reinit_depth_fraction`` · δ inside p ⊖ B_δ (never on its boundary) with the
plant's velocity scaled into C_p. No plan → the robots stop and the run ends with verdict ``"no_plan"``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hiercon_mj.drivers.base import Driver, Observation, WheelSpeeds
from hiercon_mj.drivers.estimator import make_estimator
from hiercon_mj.runtime.cells import CellIndex
from hiercon_mj.runtime.executor import PlanExecutor
from hiercon_mj.runtime.log import RunLogWriter
from hiercon_mj.runtime.observers import (
    LiveMonitor,
    LogObserver,
    Observers,
    Recorder,
    RunObserver,
    StatusPrinter,
)
from hiercon_mj.runtime.record import RunRecord
from hiercon_mj.runtime.setup import Components, Rates, loop_rates, start_condition, start_poses
from hiercon_mj.runtime.stack import RobotStack
from hiercon_mj.runtime.timing import LoopTimer
from hiercon_mj.runtime.top import StopRunError, TopLayer
from hiercon_mj.tracking import UnicycleState, make_tracker, unicycle_from_rims

#: Verdicts a run can end with.
VERDICTS = ("completed", "duration", "interrupted", "timeout", "stalled", "no_plan", "unrecoverable", "error")


@dataclasses.dataclass
class Outcome:
    """How a run ended (the loop's own result; :mod:`hiercon_mj.runtime.summary` turns it into verdicts)."""

    verdict: str
    message: str
    t_end: float
    wall_s: float
    laps: int
    steps: int
    record: RunRecord
    rates: Rates
    truth: bool
    plan_final: Any
    executor: PlanExecutor | None
    history_states: set[int]
    #: CPU seconds of the process (every thread) over the loop: with ``wall_s``, what a loaded machine
    #: took away (``hiercon bench fullstack`` reports both)
    cpu_s: float = 0.0
    #: CPU seconds of the loop's own thread over the loop (``time.thread_time``: not the log's writer thread,
    #: not other processes; ``hiercon bench fullstack``'s ratios)
    thread_cpu_s: float = 0.0


class Hierarchy:
    r"""The three layers of one experiment on one driver (see the module docstring); one run per object.

    Args:
        exp: the experiment (its ``run`` section decides laps, duration, estimator, ...).
        components: the layers (:func:`hiercon_mj.runtime.setup.build_components`).
        driver: any driver for ``exp.robots`` (not yet reset; :meth:`run` resets it).
        log: where to write the run log (``None``: no log).
        events: ``(t, callback(hierarchy))`` pairs run once when the driver time reaches ``t`` [s]
            (tests use them to push a robot into a wrong cell, or to raise KeyboardInterrupt).
        status: called with a status line every ``run.status_period`` wall seconds (``None``: stderr when
            ``status_period > 0``).
        observers: more :class:`~hiercon_mj.runtime.observers.RunObserver`\ s, notified after the built-in ones.
        timer: a :class:`~hiercon_mj.runtime.timing.LoopTimer` to split the loop's wall time into stages
            (``hiercon bench fullstack``); ``None`` (default): nothing is timed and nothing is wrapped.
    """

    def __init__(self, exp: Any, components: Components, driver: Driver, *,
                 log: RunLogWriter | None = None,
                 events: Sequence[tuple[float, Callable[[Hierarchy], None]]] = (),
                 status: Callable[[str], None] | None = None,
                 observers: Sequence[RunObserver] = (),
                 timer: LoopTimer | None = None) -> None:
        self.exp = exp
        self.c = components
        self.driver = driver
        self.log = log
        self.events = sorted(events, key=lambda e: e[0])
        self.names = tuple(r.name for r in exp.robots)
        self.rates = loop_rates(exp, driver)
        self.ws = components.workspace
        self.cells = CellIndex(self.ws, components.sets)
        self.delta = float(exp.mpc.delta)
        # the Driver ABC's true_pose returns None (no ground truth); drivers with truth override it
        self.truth_fn = driver.true_pose if type(driver).true_pose is not Driver.true_pose else None
        self.has_truth = self.truth_fn is not None
        lab = getattr(exp, "lab", None)  # the lab section's EKF noise model, when the experiment has one
        ekf_cfg = lab.ekf if exp.run.estimator == "ekf" and lab is not None and hasattr(lab, "ekf") else None
        self.estimator = make_estimator(exp.run.estimator, config=ekf_cfg)
        self.top: TopLayer | None = None
        self.stacks: dict[str, RobotStack] = {}
        self.stopped = False
        self._ran = False
        self._obs: Observation | None = None
        self.recorder = Recorder(self.names)
        self.live = LiveMonitor(log, self.recorder, delta=self.delta)
        built: list[RunObserver] = [self.recorder, self.live]
        if log is not None:
            pose_every = max(1, round((exp.run.pose_log_period or self.rates.tracker) / self.rates.estimator))
            built.append(LogObserver(log, pose_every=pose_every, wheel_base=exp.tracking.wheel_base))
        built.append(StatusPrinter(status, self.live, self.recorder))
        self.timer = timer
        self.notify = Observers([*built, *observers], wrap=timer.observer_hook if timer is not None else None)
        if timer is not None:
            timer.instrument(self)
        # one MPC per robot (warm starts stay per robot), built before the clock starts
        self._mpcs = [components.make_mpc() for _ in self.names]
        self._prewarm(components.plan)

    # -- compatibility views --------------------------------------------------------------------------
    @property
    def robots(self) -> dict[str, RobotStack]:
        """robot → its stack (what event callbacks read: ``command``, ``est``, ``cell_true``, ...)."""
        return self.stacks

    @property
    def record(self) -> RunRecord:
        return self.recorder.record

    @property
    def laps(self) -> int:
        return self.top.laps if self.top is not None else 0

    @property
    def steps(self) -> int:
        return self.top.steps if self.top is not None else 0

    @property
    def replans(self) -> int:
        return self.top.replans if self.top is not None else 0

    def _prewarm(self, plan: Any) -> None:
        """Solve each planned transition once from C_pi's centre so the MPC's per-transition matrices are
        built before the clock starts (then forget the warm start: the run's first solve starts cold)."""
        for i, name in enumerate(self.names):
            rp = plan.robots[name]
            cells = [*rp.prefix, *rp.suffix, rp.suffix[0]]
            pairs = set(itertools.pairwise(cells)) | {(c, c) for c in cells}
            mpc = self._mpcs[i]
            for ci, cj in sorted(pairs):
                mpc.step(self.c.sets.target(ci), (ci, cj), 0)
            reset = getattr(mpc, "reset_warm_start", None)
            if reset is not None:
                reset()

    # -- the run --------------------------------------------------------------------------------------
    def run(self) -> Outcome:
        """Reset the driver at the start poses, run until the lap/duration limit or a stop, stop the robots.

        Ctrl-C (KeyboardInterrupt) ends the run with verdict ``"interrupted"``; any other exception ends
        it with ``"error"`` after stopping the robots, and is re-raised by the caller (the summary is still
        written by :func:`hiercon_mj.runtime.runner.run_experiment`).
        """
        if self._ran:
            raise RuntimeError("a Hierarchy runs once; build a new one for another run")
        self._ran = True
        run, rates, driver = self.exp.run, self.rates, self.driver
        dt, mpc_every, tracker_every = rates.estimator, rates.mpc_every, rates.tracker_every
        wall0 = time.perf_counter()
        self._cpu0 = time.process_time()
        self._tcpu0 = time.thread_time()
        next_status = wall0 + run.status_period if run.status_period > 0 else math.inf
        verdict, message, t, tick, ev = "completed", "", 0.0, 0, 0
        try:
            obs = driver.reset(poses=start_poses(self.exp), seed=run.seed)
            self.estimator.reset(obs)
            self._start(obs)
            while True:
                t = tick * dt
                self._sense(t, obs if tick == 0 else driver.observe(), tick)
                if tick % mpc_every == 0:
                    self._period(t)
                    if run.laps is not None and self.laps >= run.laps:
                        verdict, message = "completed", f"{self.laps} lap(s) completed"
                        break
                    if run.duration is not None and t >= run.duration - 1e-9:
                        verdict, message = "duration", f"duration {run.duration:g} s reached"
                        break
                    if t >= run.max_time:
                        raise StopRunError("timeout", f"max_time {run.max_time:g} s reached before the goal")
                if tick % tracker_every == 0:
                    self._bottom(t)
                while ev < len(self.events) and self.events[ev][0] <= t + 1e-9:
                    self.events[ev][1](self)
                    ev += 1
                if next_status < math.inf and time.perf_counter() >= next_status:
                    self.notify.status(t, time.perf_counter() - wall0)
                    next_status = time.perf_counter() + run.status_period
                tick += 1
                driver.wait_until(tick * dt)
        except StopRunError as stop:
            verdict, message = stop.verdict, stop.message
        except KeyboardInterrupt:
            verdict, message = "interrupted", f"interrupted at t = {t:.2f} s"
        except BaseException as exc:
            self._finish(t, "error", f"{type(exc).__name__}: {exc}", wall0)
            raise
        return self._finish(t, verdict, message, wall0)

    def _finish(self, t: float, verdict: str, message: str, wall0: float) -> Outcome:
        self._safe_stop()
        self._t_end, self._wall = t, time.perf_counter() - wall0
        self._tcpu = time.thread_time() - self._tcpu0  # read first: the process's window holds the thread's
        self._cpu = time.process_time() - self._cpu0
        if self.timer is not None:
            self.timer.finish(self._wall, thread_cpu=self._tcpu)
        self.notify.end(t, verdict, message, self._wall)
        return self._outcome(verdict, message)

    def _outcome(self, verdict: str, message: str) -> Outcome:
        top = self.top
        return Outcome(verdict, message, getattr(self, "_t_end", 0.0), getattr(self, "_wall", 0.0), self.laps,
                       self.steps, self.record, self.rates, self.has_truth,
                       top.plan if top is not None else self.c.plan, top.executor if top is not None else None,
                       set(top.history_states) if top is not None else set(), getattr(self, "_cpu", 0.0),
                       getattr(self, "_tcpu", 0.0))

    def partial_outcome(self, message: str) -> Outcome:
        """The :class:`Outcome` of a run that ended with an exception (verdict ``"error"``)."""
        return self._outcome("error", message)

    def _safe_stop(self) -> None:
        """Zero wheel speeds to every robot (the safe state), logged as the last wheel command.

        A driver that cannot even stop (a dead radio) is reported on stderr, not raised: the run is ending
        and its log and summary must still be written (the lab driver's own watchdog stops the robots)."""
        import sys

        self.stopped = True
        try:
            self.driver.stop()
            t = float(self.driver.time)
        except Exception as exc:
            print(f"hiercon: driver.stop() failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            return
        self.notify.stopped(t)

    # -- start ------------------------------------------------------------------------------------------
    def _start(self, obs: Observation) -> None:
        exp = self.exp
        est = self.estimator.update(obs)
        start_cells = tuple(self.c.start_cells)
        self.top = TopLayer(self.c.planner, self.c.plan, self.names, start_cells, cells=self.cells,
                            completion_margin=float(exp.run.completion_margin or self.delta),
                            exclusive_cells=exp.run.exclusive_cells, max_replans=exp.run.max_replans,
                            transition_timeout=exp.run.transition_timeout, start=start_condition(exp),
                            enforce_start=exp.run.start_assumption, start_wait=exp.run.start_wait,
                            order_moves=exp.run.order_moves, team_execution=exp.run.team_execution,
                            formula=exp.spec.formula or None,
                            labels={c.name: c.label for c in self.ws.cells})
        cmds = self.top.commands()
        for i, name in enumerate(self.names):
            cell = start_cells[i]
            mid_xy = self.cells.project_eroded(np.array(exp.robots[i].start, dtype=float), cell)
            tracker = make_tracker(exp.tracking)
            x, y, th = (float(v) for v in est[name])
            tracker.reset(UnicycleState(x, y, th, 0.0, 0.0))
            stack = RobotStack(name, i, mpc=self._mpcs[i], tracker=tracker, tracking=exp.tracking,
                               period=exp.mpc.period, horizon=exp.mpc.horizon, lookahead=exp.run.goto_lookahead,
                               mid=np.array([mid_xy[0], mid_xy[1], 0.0, 0.0]), command=cmds[name],
                               measured=exp.run.mid_state == "measured", accept_hold=self.cells.in_invariant,
                               dv_max=exp.mpc.dv_max)
            stack.est = np.asarray(est[name], dtype=float)
            lead = getattr(self.driver, "reference_lead", None)
            stack.lead = float(lead(name)) if callable(lead) else 0.0
            stack.cell_est = self.cells.cell_of(float(stack.est[0]), float(stack.est[1]), (cell,))
            self.stacks[name] = stack
        self.top.observe_cells(tuple(s.cell_est for s in self.stacks.values()))
        if self.timer is not None:
            self.timer.instrument_stacks(self.stacks)
        self.notify.start(self)
        self.notify.plan(0.0, self._plan_entry(0.0, "initial", "start", self.c.plan, start_cells, None))
        for s in self.stacks.values():
            self.notify.episode(0.0, s.name, s.command, s.mid, None, True)

    def info(self) -> dict[str, Any]:
        """The run's header (``/run/info``): experiment, robots, driver, rates, cells, formula, config."""
        from hiercon_mj.runtime.log import toml_dumps

        exp = self.exp
        return {
            "experiment": exp.name, "robots": list(self.names), "driver": type(self.driver).__name__,
            "mode": exp.tracking.mode, "seed": exp.run.seed, "mid_state": exp.run.mid_state,
            "periods": self.rates.to_json(),
            "cells": [{"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in self.ws.cells],
            "start_poses": {k: list(v) for k, v in start_poses(exp).items()}, "formula": exp.spec.formula,
            "wheel_base": exp.tracking.wheel_base, "delta": self.delta, "horizon": exp.mpc.horizon,
            "truth": self.has_truth, "config_toml": toml_dumps(exp.to_dict()),
        }

    # -- sense (every estimator tick) -----------------------------------------------------------------
    def _sense(self, t: float, obs: Observation, tick: int) -> None:
        """Estimate, then the cells of truth and estimate (latching strays for the top layer)."""
        self._obs = obs
        est = self.estimator.update(obs)
        truth_fn, cells, notify = self.truth_fn, self.cells, self.notify
        samples = []
        team_changed = est_changed = False
        for name, s in self.stacks.items():
            e = est[name]
            s.est = e
            truth = truth_fn(name) if truth_fn is not None else e
            samples.append((name, obs.robots[name], e, truth))
            cmd = s.command
            cur = s.cell_true
            s_cell, s.cache_true = cells.cell_cached(s.cache_true, cur, float(truth[0]), float(truth[1]), (cur, *cmd))
            if s_cell != cur or tick == 0:
                s.cell_true = s_cell
                notify.cell(t, name, cur, s_cell, s_cell in cmd, cmd)
                team_changed = True
            cur = s.cell_est
            e_cell, s.cache_est = cells.cell_cached(s.cache_est, cur, float(e[0]), float(e[1]), (cur, *cmd))
            if e_cell != cur:
                s.cell_est = e_cell
                est_changed = True
                if e_cell not in cmd and s.stray is None:  # latched until the next period boundary
                    s.stray = f"{name} entered {e_cell or 'no cell'} at t = {t:.2f} s (commanded {cmd[0]}->{cmd[1]})"
                    if self.exp.run.brake_on_stray:
                        s.brake(t)
        notify.sensed(t, tick, samples)
        if team_changed:
            notify.team_cells(t, tuple(s.cell_true for s in self.stacks.values()))
        if est_changed:
            self.top.observe_cells(tuple(s.cell_est for s in self.stacks.values()))

    # -- top + middle layers (every T) ------------------------------------------------------------------
    def _period(self, t: float) -> None:
        top, stacks = self.top, self.stacks
        for s in stacks.values():
            s.advance_model(t)  # x_m reaches t on its own model
        deviations = top.deviations(stacks)
        if deviations:
            self._replan(t, "; ".join(deviations))
        if top.asynchronous:
            changed, team_step, lap = top.advance_async(stacks)
            if changed:
                self._advance_robots(t, changed, team_step, lap)
        else:
            advanced = top.advance_if_complete(stacks)
            if advanced is not None:
                self._advance(t, *advanced)
        self._apply_holds(t)
        top.account(stacks)
        failures = self._solve_all(t)
        if failures:
            self._replan(t, "MPC infeasible: " + "; ".join(failures))
            self._apply_holds(t)
            failures = self._solve_all(t)
            if failures:
                self.notify.plan(t, self._plan_entry(t, "replan", "MPC infeasible after replan", None, None,
                                                     "; ".join(failures)))
                raise StopRunError("unrecoverable", "MPC infeasible after a replan: " + "; ".join(failures))
        self.notify.period(t, stacks)
        top.stalled(t)

    def _solve_all(self, t: float) -> list[str]:
        failures = []
        for s in self.stacks.values():
            solve = s.solve(t)
            self.notify.solved(t, solve)
            if not solve.result.success:
                failures.append(f"{s.name} {solve.transition[0]}->{solve.transition[1]} (n={solve.n}): "
                                f"{solve.result.reason}")
        return failures

    def _advance(self, t: float, commands: dict[str, tuple[str, str]], lap: bool) -> None:
        self.notify.step(t, self.top, lap)
        for s in self.stacks.values():
            self._command(t, s, commands[s.name], "completed")
        self.top.step_started = t

    def _advance_robots(self, t: float, commands: dict[str, tuple[str, str]], team_step: bool, lap: bool) -> None:
        """Asynchronous execution: the robots that completed their steps get their next commands."""
        if team_step:
            self.notify.step(t, self.top, lap)
        for name, command in commands.items():
            self._command(t, self.stacks[name], command, "completed")
        self.top.step_started = t

    def _command(self, t: float, s: RobotStack, command: tuple[str, str], ended: str | None) -> None:
        self.notify.episode(t, s.name, command, s.mid, ended, True)
        s.command_transition(command)

    def _apply_holds(self, t: float) -> None:
        decision = self.top.holds(self.stacks, t)
        for name, sample in decision.starts.items():
            self.stacks[name].pending_start = sample
        for s in self.stacks.values():
            eff = decision.effective[s.name]
            if eff != s.effective:  # a hold starts or ends: a new P2 episode
                self.notify.episode(t, s.name, eff, s.mid, "completed", False)
                s.set_effective(eff)

    def _replan(self, t: float, reason: str) -> None:
        def failed(error: str, cells: tuple[str | None, ...]) -> None:
            self.notify.plan(t, self._plan_entry(t, "replan", reason, None, cells, error, attempt=True))

        new = self.top.replan(t, reason, self.stacks, on_failure=failed)
        self.notify.plan(t, self._plan_entry(t, "replan", reason, new.plan, new.cells, None, attempt=True))
        for s in self.stacks.values():
            cell = new.commands[s.name][0]
            before = s.mid.copy()
            self.notify.episode(t, s.name, new.commands[s.name], before, "aborted", True)
            if not self.cells.in_invariant(cell, s.mid):
                self.notify.reinit(t, s.name, before, s.piece)
                s.reinit(t, self.cells.reinit_state(s.est[:2], s.velocity(), cell,
                                                    depth=self.exp.run.reinit_depth_fraction * self.delta))
            s.command_transition(new.commands[s.name])
        self.top.step_started = t

    # -- bottom layer (every tracker period) ----------------------------------------------------------
    def _bottom(self, t: float) -> None:
        out: dict[str, WheelSpeeds] = {}
        obs_robots = self._obs.robots
        wheel_base = self.exp.tracking.wheel_base
        for name, s in self.stacks.items():
            ws = obs_robots[name].wheel_speeds
            s.vw = unicycle_from_rims(float(ws[0]), float(ws[1]), wheel_base=wheel_base)
            ref, cmd, wheels = s.control(t)
            out[name] = wheels
            self.notify.controlled(t, name, ref, cmd, wheels)
        self.driver.command(out)

    # -- plan entries -----------------------------------------------------------------------------------
    def _plan_entry(self, t: float, event: str, reason: str, plan: Any, cells: Sequence[str | None] | None,
                    error: str | None, *, attempt: bool = False) -> dict[str, Any]:
        top = self.top
        automaton = top.automaton if top is not None else None
        entry: dict[str, Any] = {"t": t, "event": event, "reason": reason, "success": plan is not None,
                                 "start_cells": list(cells) if cells is not None else [],
                                 "automaton_states": sorted(top.history_states) if automaton else None,
                                 "error": error}
        if plan is not None:
            formula = self.exp.spec.formula
            if formula:
                from hiercon_mj.spec import evaluate

                entry["satisfies"] = bool(evaluate(formula, list(plan.word.prefix), list(plan.word.cycle)))
            entry.update(
                robots={n: {"prefix": list(rp.prefix), "suffix": list(rp.suffix)} for n, rp in plan.robots.items()},
                team_prefix=[list(c) for c in plan.team_prefix],
                team_suffix=[list(c) for c in plan.team_suffix],
                cost=float(plan.cost),
            )
        entry["plan"] = plan
        entry["attempt"] = attempt
        return entry
