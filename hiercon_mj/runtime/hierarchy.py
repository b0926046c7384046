r"""The hierarchy at run time: planner → MPC → tracker → driver, each layer at its own time scale.

One loop, ticking at the estimator period, for one robot or a team, against any
:class:`~hiercon_mj.drivers.base.Driver` (it never knows which)::

    every estimator tick (t = i·Δ):   obs = driver.observe();  x̂ = estimator.update(obs)
    every T (middle layer):           top layer (event time): deviations → replan; completions → advance
                                      x_m ← model;  res = mpc.step(x_m, (c_i, c_j), n);  interpolator.push
    every tracker period:             ref = T_α,T(t)  (thesis)  |  MPC position k periods ahead (hardware)
                                      (v, ω) = tracker.step(x̂, ref, t);  driver.command(wheels(v, ω))
    driver.wait_until(t + Δ)

Decisions (the thesis leaves them open; each is documented where it acts):

* **Mid-level state.** The MPC runs on its *own* double-integrator state x_m — the abstraction S_2 — not on
  the measured plant: after each solve, x_m(t + T) = predicted x[1] (``run.mid_state = "model"``). P1 is
  the bottom layer's promise that the plant stays within δ of T_T(x_m), so the hierarchy never feeds the
  plant back into S_2 while the contracts hold. ``"measured"`` instead starts each solve from the estimated
  position with the model's velocity (what the thesis's hardware runs did; an MPC then fails when the
  robot strays, which triggers recovery).
* **Re-initialisation on replan.** x_m is kept where it is valid for the new plan (in C_p of the robot's
  actual cell); otherwise it is reset to the estimated position, projected into p ⊖ B_δ towards the cell's
  centre, with zero velocity — (p, 0) with p ∈ p ⊖ B_δ is in C_p (rest is invariant), so the MPC's start
  assumption holds. A reset starts a new piece of the mid-level signal for P1.
* **Completion (event time).** Robot r has completed its transition (c_i, c_j) at a period boundary when
  x_m ∈ C_pj (the 4-D invariant set) *and* the estimated plant position is inside p_j ⊖ B_m (L∞ depth ≥
  m = ``run.completion_margin``, default δ). The team advances when every robot has completed.
* **Teams.** With ``run.exclusive_cells`` a robot whose next cell is still occupied (by the estimate of
  another robot) holds in its cell (MPC stay transition) until the occupant has left — decided when the move
  would start, never once it is under way (that would turn the robot back); a cycle of robots all
  waiting on each other is released at once (counted in the summary). P2 judges what the middle layer was
  asked: the hold (a stay) and the move after it are separate episodes, each with its own N periods.
* **Recovery.** A robot whose estimate enters a cell other than its command's c_i, c_j (detected at every
  estimator tick, latched, acted on at the next period boundary — the top layer runs on the middle layer's
  grid, and the bottom layer keeps tracking meanwhile), or an infeasible MPC, triggers a replan from the
  team's actual (estimated) cells and the Büchi states consistent with the history (the automaton is run
  on every change of the estimated team configuration). No plan → the robots stop and the run ends with
  verdict ``"no_plan"``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hiercon_mj.contracts.geometry import union_depth
from hiercon_mj.contracts.monitors import Command
from hiercon_mj.drivers.base import Driver, Observation, WheelSpeeds
from hiercon_mj.drivers.estimator import make_estimator
from hiercon_mj.errors import PlanningError
from hiercon_mj.experiment import Experiment
from hiercon_mj.runtime.executor import PlanExecutor, hold_decisions
from hiercon_mj.runtime.log import RunLogWriter
from hiercon_mj.runtime.record import EpisodeBuilder, RunRecord
from hiercon_mj.runtime.setup import Components, Rates, loop_rates, project_into, start_poses
from hiercon_mj.tracking import (
    Reference,
    StreamingInterpolator,
    UnicycleState,
    make_tracker,
    unicycle_from_wheels,
    wheels_from_unicycle,
)

#: Verdicts a run can end with.
VERDICTS = ("completed", "duration", "interrupted", "timeout", "stalled", "no_plan", "unrecoverable", "error")


@dataclasses.dataclass
class _Robot:
    """Run-time state of one robot's stack."""

    name: str
    index: int
    tracker: Any
    mpc: Any
    interp: StreamingInterpolator
    mid: np.ndarray  # (4,) mid-level state x_m
    command: tuple[str, str]
    effective: tuple[str, str]
    n: int = 0
    last: Any = None  # last successful MpcResult
    last_t0: float = 0.0
    est: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    vw: tuple[float, float] = (0.0, 0.0)
    cell_est: str | None = None
    cell_true: str | None = None
    piece: int = 0
    episode: EpisodeBuilder | None = None
    stray: str | None = None  # first uncommanded cell the estimate entered since the last period
    p1_reported: bool = False
    p1_index: int = 0
    # cell-membership caches (see Hierarchy._cell_cached): (cell, x, y, r²) of the last full test
    cache_true: tuple[str, float, float, float] | None = None
    cache_est: tuple[str, float, float, float] | None = None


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


class _StopRunError(Exception):
    def __init__(self, verdict: str, message: str) -> None:
        super().__init__(message)
        self.verdict = verdict
        self.message = message


class Hierarchy:
    """The three layers of one experiment on one driver (see the module docstring); one run per object.

    Args:
        exp: the experiment (its ``run`` section decides laps, duration, estimator, ...).
        components: the layers (:func:`hiercon_mj.runtime.setup.build_components`).
        driver: any driver for ``exp.robots`` (not yet reset; :meth:`run` resets it).
        log: where to write the run log (``None``: no log).
        events: ``(t, callback(hierarchy))`` pairs run once when the driver time reaches ``t`` [s]
            (tests use them to push a robot into a wrong cell, or to raise KeyboardInterrupt).
        status: called with a status line every ``run.status_period`` wall seconds (``None``: stderr when
            ``status_period > 0``).
    """

    def __init__(self, exp: Experiment, components: Components, driver: Driver, *,
                 log: RunLogWriter | None = None,
                 events: Sequence[tuple[float, Callable[[Hierarchy], None]]] = (),
                 status: Callable[[str], None] | None = None) -> None:
        self.exp = exp
        self.c = components
        self.driver = driver
        self.log = log
        self.events = sorted(events, key=lambda e: e[0])
        self.status = status
        self.names = tuple(r.name for r in exp.robots)
        self.rates = loop_rates(exp, driver)
        self.ws = components.workspace
        self.sets = components.sets
        self.delta = float(exp.mpc.delta)
        self.margin = float(exp.run.completion_margin or self.delta)
        self.hardware = exp.tracking.mode == "hardware"
        self.truth_fn = driver.true_pose if type(driver).true_pose is not Driver.true_pose else None
        self.record = RunRecord.for_robots(self.names)
        lab = getattr(exp, "lab", None)  # the lab section's EKF noise model, when the experiment has one
        ekf_cfg = lab.ekf if exp.run.estimator == "ekf" and lab is not None and hasattr(lab, "ekf") else None
        self.estimator = make_estimator(exp.run.estimator, config=ekf_cfg)
        self.executor: PlanExecutor | None = None
        self.plan = components.plan
        self.replans = 0
        self.automaton = getattr(components.planner, "automaton", None)
        self.history_states: set[int] = set()
        self._last_team_est: tuple[str | None, ...] | None = None
        self._rows = {c.name: [(float(a[0]), float(a[1]), float(bi) + 1e-9 * (abs(a[0]) + abs(a[1])))
                               for a, bi in zip(c.polytope.A, c.polytope.b, strict=True)] for c in self.ws.cells}
        self._inv = {c.name: self.sets.invariant_hrep(c.name) for c in self.ws.cells}
        self._wheel_base = exp.tracking.wheel_base
        # 1 / |a_k| per row, for the L2 depth of a point in a cell (the membership cache's radius)
        self._inv_norm = {c.name: [1.0 / math.hypot(float(a[0]), float(a[1])) if (a[0] or a[1]) else 0.0
                                   for a in c.polytope.A] for c in self.ws.cells}
        self._ero = {c.name: self.sets.eroded_hrep(c.name) for c in self.ws.cells}
        self._center = {c.name: self.sets.target(c.name)[:2] for c in self.ws.cells}
        self.robots: dict[str, _Robot] = {}
        self.stopped = False
        self._ran = False
        self._step_started = 0.0
        self._laps_before = 0
        self._steps_before = 0
        self._pose_every = max(1, round((exp.run.pose_log_period or self.rates.tracker) / self.rates.estimator))
        # one MPC per robot (warm starts stay per robot), built before the clock starts
        self._mpcs = [components.make_mpc() for _ in self.names]
        self._prewarm(components.plan)

    def _prewarm(self, plan: Any) -> None:
        """Solve each planned transition once from C_pi's centre so the MPC's per-transition matrices are
        built before the clock starts (then forget the warm start: the run's first solve starts cold)."""
        for i, name in enumerate(self.names):
            rp = plan.robots[name]
            cells = [*rp.prefix, *rp.suffix, rp.suffix[0]]
            pairs = set(itertools.pairwise(cells)) | {(c, c) for c in cells}
            mpc = self._mpcs[i]
            for ci, cj in sorted(pairs):
                mpc.step(self.sets.target(ci), (ci, cj), 0)
            reset = getattr(mpc, "reset_warm_start", None)
            if reset is not None:
                reset()

    # -- geometry helpers ---------------------------------------------------------------------------
    def _in_cell(self, name: str | None, x: float, y: float) -> bool:
        """Closed-cell test (1e-9 m tolerance) with plain floats: this runs twice per robot per tick."""
        if name is None:
            return False
        for a0, a1, bi in self._rows[name]:  # noqa: SIM110 - a plain loop is 2x faster than all(genexpr)
            if a0 * x + a1 * y > bi:
                return False
        return True

    def _cell_of(self, x: float, y: float, hint: Sequence[str | None] = ()) -> str | None:
        for h in hint:
            if h is not None and self._in_cell(h, x, y):
                return h
        for name in self._rows:
            if self._in_cell(name, x, y):
                return name
        return None

    def _cell_cached(self, cache: tuple[str, float, float, float] | None, current: str | None, x: float, y: float,
                     hint: Sequence[str | None]) -> tuple[str | None, tuple[str, float, float, float] | None]:
        """``_cell_of(x, y, (current, ...))`` and the new cache, skipping the half-plane tests when exact.

        ``cache = (cell, x0, y0, r²)`` says (x0, y0) lies at L2 depth ≥ 2r inside ``cell`` (every half-plane
        a·p ≤ b has slack ≥ 2r·|a|). A point within r of (x0, y0) then has slack ≥ r·|a| > 0 in every row:
        it is inside ``cell`` whatever the rounding (r ≥ 5e-7 m, far above it), so when ``cell`` is
        ``current`` (the first hint) the answer is ``current`` — the same result as the full test.
        """
        if cache is not None and current is not None and cache[0] == current:
            dx = x - cache[1]
            dy = y - cache[2]
            if dx * dx + dy * dy < cache[3]:
                return current, cache
        cell = self._cell_of(x, y, hint)
        if cell is None:
            return None, None
        depth = math.inf
        for (a0, a1, bi), inv in zip(self._rows[cell], self._inv_norm[cell], strict=True):
            d = (bi - (a0 * x + a1 * y)) * inv
            if d < depth:
                depth = d
        if not depth > 1e-6:
            return cell, None
        r = 0.5 * depth
        return cell, (cell, x, y, r * r)

    def _vw(self, ro: Any) -> tuple[float, float]:
        """(v, ω) from the measured wheel speeds (the bottom layer's inverse wheel map)."""
        ws = ro.wheel_speeds
        return unicycle_from_wheels(WheelSpeeds(float(ws[0]), float(ws[1])), wheel_base=self._wheel_base)

    def _in_invariant(self, cell: str, x: np.ndarray) -> bool:
        A, b = self._inv[cell]
        return bool(np.all(A @ x <= b + 1e-7))

    # -- the run --------------------------------------------------------------------------------------
    def run(self) -> Outcome:
        """Reset the driver at the start poses, run until the lap/duration limit or a stop, stop the robots.

        Ctrl-C (KeyboardInterrupt) ends the run with verdict ``"interrupted"``; any other exception ends
        it with ``"error"`` after stopping the robots, and is re-raised by the caller (the summary is still
        written by :func:`hiercon_mj.runtime.runner.run_experiment`).
        """
        exp = self.exp
        rates = self.rates
        dt = rates.estimator
        wall0 = time.perf_counter()
        verdict, message = "completed", ""
        t = 0.0
        if self._ran:
            raise RuntimeError("a Hierarchy runs once; build a new one for another run")
        self._ran = True
        laps_goal = exp.run.laps
        duration = exp.run.duration
        status_period = exp.run.status_period
        next_status = wall0 + status_period if status_period > 0 else math.inf
        tick = 0
        ev = 0
        mpc_every, tracker_every = rates.mpc_every, rates.tracker_every
        events, n_events = self.events, len(self.events)
        timed = next_status < math.inf  # without status lines the wall clock is read only at the end
        driver = self.driver
        try:
            obs = self.driver.reset(poses=start_poses(exp), seed=exp.run.seed)
            self.estimator.reset(obs)
            self._start(obs)
            while True:
                t = tick * dt
                if tick:
                    obs = driver.observe()
                self._sense(t, obs, tick)
                if tick % mpc_every == 0:
                    self._period(t)
                    if laps_goal is not None and self.executor is not None and self.executor_laps >= laps_goal:
                        verdict, message = "completed", f"{self.executor_laps} lap(s) completed"
                        break
                    if duration is not None and t >= duration - 1e-9:
                        verdict, message = "duration", f"duration {duration:g} s reached"
                        break
                    if t >= exp.run.max_time:
                        raise _StopRunError("timeout", f"max_time {exp.run.max_time:g} s reached before the goal")
                if tick % tracker_every == 0:
                    self._bottom(t)
                while ev < n_events and events[ev][0] <= t + 1e-9:
                    events[ev][1](self)
                    ev += 1
                if timed:
                    now = time.perf_counter()
                    if now >= next_status:
                        self._status(t, now - wall0)
                        next_status = now + status_period
                tick += 1
                driver.wait_until(tick * dt)
        except _StopRunError as stop:
            verdict, message = stop.verdict, stop.message
        except KeyboardInterrupt:
            verdict, message = "interrupted", f"interrupted at t = {t:.2f} s"
        except BaseException as exc:
            verdict, message = "error", f"{type(exc).__name__}: {exc}"
            self._safe_stop()
            self._t_end, self._wall = t, time.perf_counter() - wall0
            self._final(t, verdict, message, self._wall)
            raise
        self._safe_stop()
        wall = time.perf_counter() - wall0
        self._final(t, verdict, message, wall)
        return Outcome(verdict, message, t, wall, self.executor_laps, self.executor_steps, self.record, rates,
                       self.truth_fn is not None, self.plan, self.executor, set(self.history_states))

    def partial_outcome(self, message: str) -> Outcome:
        """The :class:`Outcome` of a run that ended with an exception (verdict ``"error"``)."""
        return Outcome("error", message, getattr(self, "_t_end", 0.0), getattr(self, "_wall", 0.0),
                       self.executor_laps, self.executor_steps, self.record, self.rates, self.truth_fn is not None,
                       self.plan, self.executor, set(self.history_states))

    @property
    def executor_laps(self) -> int:
        return self._laps_before + (self.executor.laps if self.executor else 0)

    @property
    def executor_steps(self) -> int:
        return self._steps_before + (self.executor.steps_taken if self.executor else 0)

    def _safe_stop(self) -> None:
        """Zero wheel speeds to every robot (the safe state), logged as the last wheel command.

        A driver that cannot even stop (a dead radio) is reported on stderr, not raised: the run is ending
        and its log and summary must still be written (the lab driver's own watchdog stops the robots)."""
        self.stopped = True
        try:
            self.driver.stop()
            t = float(self.driver.time)
        except Exception as exc:
            print(f"hiercon: driver.stop() failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            return
        for name in self.names:
            self._log_robot(name, "wheels", t, {"left": 0.0, "right": 0.0})

    # -- start ------------------------------------------------------------------------------------------
    def _start(self, obs: Observation) -> None:
        exp = self.exp
        est = self.estimator.update(obs)
        start_cells = tuple(self.c.start_cells)
        self.executor = PlanExecutor.from_plan(self.plan, self.names, start_cells)
        cmds = self.executor.commands()
        for i, name in enumerate(self.names):
            r0 = exp.robots[i]
            pos = np.array(r0.start, dtype=float)
            cell = start_cells[i]
            A, b = self._ero[cell]
            mid_xy = project_into(pos, A, b, self._center[cell])
            tracker = make_tracker(exp.tracking)
            x, y, th = (float(v) for v in est[name])
            tracker.reset(UnicycleState(x, y, th, 0.0, 0.0))
            rob = _Robot(
                name=name, index=i, tracker=tracker, mpc=self._mpcs[i],
                interp=StreamingInterpolator(exp.mpc.period, exp.tracking.alpha),
                mid=np.array([mid_xy[0], mid_xy[1], 0.0, 0.0]), command=cmds[name], effective=cmds[name],
            )
            rob.est = np.asarray(est[name], dtype=float)
            rob.cell_est = self._cell_of(float(rob.est[0]), float(rob.est[1]), (cell,))
            self.robots[name] = rob
        self._init_history(tuple(self.robots[n].cell_est for n in self.names))
        self._log("/run/info", 0.0, self._info())
        self._log_plan(0.0, "initial", "start", self.plan, start_cells, None)
        for rob in self.robots.values():
            self._new_command(rob, 0.0, rob.command)

    def _info(self) -> dict[str, Any]:
        exp = self.exp
        from hiercon_mj.runtime.log import toml_dumps

        return {
            "experiment": exp.name,
            "robots": list(self.names),
            "driver": type(self.driver).__name__,
            "mode": exp.tracking.mode,
            "seed": exp.run.seed,
            "mid_state": exp.run.mid_state,
            "periods": self.rates.to_json(),
            "cells": [{"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in self.ws.cells],
            "start_poses": {k: list(v) for k, v in start_poses(exp).items()},
            "formula": exp.spec.formula,
            "wheel_base": exp.tracking.wheel_base,
            "delta": self.delta,
            "horizon": exp.mpc.horizon,
            "truth": self.truth_fn is not None,
            "config_toml": toml_dumps(exp.to_dict()),
        }

    # -- sensing (every estimator tick) ---------------------------------------------------------------
    def _sense(self, t: float, obs: Observation, tick: int) -> None:
        self._obs = obs
        est = self.estimator.update(obs)
        log_pose = self.log is not None and tick % self._pose_every == 0
        changed = False
        est_changed = False
        truth_fn = self.truth_fn
        robots = self.robots
        recs = self.record.robots
        obs_robots = obs.robots
        for name in self.names:
            rob = robots[name]
            ro = obs_robots[name]
            e = est[name]
            rob.est = e
            rec = recs[name]
            rec.pose_samples += 1
            if ro.pose is None:
                rec.pose_invalid += 1
            ex, ey = float(e[0]), float(e[1])
            if truth_fn is not None:
                truth = truth_fn(name)
                tx, ty = float(truth[0]), float(truth[1])
            else:
                truth = e
                tx, ty = ex, ey
            rec.plant_t.append(t)
            rec.plant_xy.append((tx, ty))
            rec.est_xy.append((ex, ey))
            command = rob.command
            cur = rob.cell_true
            cell_true, rob.cache_true = self._cell_cached(rob.cache_true, cur, tx, ty, (cur, *command))
            if cell_true != cur or not rec.cells:
                commanded = cell_true in command
                if not commanded:
                    self._log("/contracts", t, {
                        "contract": "P3", "robot": name, "event": "violation", "margin": None,
                        "detail": f"{name} entered {cell_true or 'no cell'} under command "
                                  f"{command[0]}->{command[1]} (live)"})
                rec.cells.append((t, cell_true))
                self._log_robot(name, "cell", t, {"previous": cur, "cell": cell_true,
                                                  "commanded": commanded})
                rob.cell_true = cell_true
                changed = True
            cur = rob.cell_est
            cell_est, rob.cache_est = self._cell_cached(rob.cache_est, cur, ex, ey, (cur, *command))
            if cell_est != cur:
                rob.cell_est = cell_est
                est_changed = True
                if cell_est not in command and rob.stray is None:
                    # latched until the next period boundary, where the top layer replans
                    rob.stray = (f"{name} entered {cell_est or 'no cell'} at t = {t:.2f} s "
                                 f"(commanded {command[0]}->{command[1]})")
            if log_pose:
                ws = ro.wheel_speeds
                rob.vw = self._vw(ro)
                if truth_fn is not None:
                    self._log_robot(name, "pose_true", t, {"x": truth[0], "y": truth[1], "theta": truth[2]})
                p = ro.pose
                self._log_robot(name, "pose_observed", t, {
                    "valid": p is not None,
                    "x": None if p is None else p[0], "y": None if p is None else p[1],
                    "theta": None if p is None else p[2], "pose_time": ro.pose_time,
                    "odom_x": ro.odometry[0], "odom_y": ro.odometry[1], "odom_theta": ro.odometry[2],
                    "wheel_left": ws[0], "wheel_right": ws[1],
                })
                self._log_robot(name, "estimate", t, {"x": e[0], "y": e[1], "theta": e[2], "v": rob.vw[0],
                                                      "omega": rob.vw[1]})
        if changed:
            self.record.team_cells.append((t, tuple(robots[n].cell_true for n in self.names)))
        # The estimated team cells change only here (start: _init_history), so unchanged cells mean
        # team_est == _last_team_est already.
        if est_changed:
            team_est = tuple(robots[n].cell_est for n in self.names)
            if team_est != self._last_team_est:
                self._step_history(team_est)

    # -- automaton history ---------------------------------------------------------------------------------
    def _init_history(self, cells: tuple[str | None, ...]) -> None:
        self._last_team_est = cells
        aut = self.automaton
        if aut is None or any(c is None for c in cells):
            self.history_states = set()
            return
        self.history_states = set(aut.step({aut.initial}, self.c.planner.valuation(cells)))

    def _step_history(self, cells: tuple[str | None, ...]) -> None:
        self._last_team_est = cells
        aut = self.automaton
        if aut is None or any(c is None for c in cells):
            return
        self.history_states = set(aut.step(self.history_states, self.c.planner.valuation(cells)))

    # -- middle and top layers (every T) -----------------------------------------------------------------
    def _period(self, t: float) -> None:
        exp = self.exp
        T = exp.mpc.period
        # 1. the mid-level state reaches time t (S_2 evolves on its own model)
        for rob in self.robots.values():
            if rob.last is not None and abs(rob.last_t0 + T - t) < 1e-9:
                rob.mid = np.array(rob.last.states[1], dtype=float)
            if exp.run.mid_state == "measured":
                rob.mid = np.array([rob.est[0], rob.est[1], rob.mid[2], rob.mid[3]])
        # 2. top layer, event time: deviations → replan
        strays = [r.stray for r in self.robots.values() if r.stray is not None]
        strays += [f"{r.name} is in {r.cell_est or 'no cell'} (commanded {r.command[0]}->{r.command[1]})"
                   for r in self.robots.values() if r.stray is None and r.cell_est not in r.command]
        for r in self.robots.values():
            r.stray = None
        if strays:
            self._replan(t, "; ".join(strays))
        # 3. completions → advance (event time)
        self._advance_if_complete(t)
        # 4. team holds (next cell still occupied)
        self._holds(t)
        # 5. middle layer
        failures = self._solve_all(t)
        if failures:
            self._replan(t, "MPC infeasible: " + "; ".join(failures))
            self._holds(t)
            failures = self._solve_all(t)
            if failures:
                self._log_plan(t, "replan", "MPC infeasible after replan", None, None, "; ".join(failures))
                raise _StopRunError("unrecoverable", "MPC infeasible after a replan: " + "; ".join(failures))
        for rob in self.robots.values():
            rec = self.record.robots[rob.name]
            rec.mid_t.append(t)
            rec.mid_state.append(rob.mid.copy())
            rec.mid_piece.append(rob.piece)
            if rob.episode is not None:
                rob.episode.t.append(t)
                rob.episode.states.append(rob.mid.copy())
            if not rob.p1_reported:
                self._online_p1(rob, rec)
        if t - self._step_started > exp.run.transition_timeout:
            raise _StopRunError("stalled", f"plan step {self.executor_steps} did not complete within "
                        f"{exp.run.transition_timeout:g} s (at t = {t:.2f} s)")

    def _online_p1(self, rob: _Robot, rec: Any) -> None:
        """P1 on the last mid-level segment, as the run goes: the first violation per robot goes to
        ``/contracts`` at once (the end-of-run monitors give the verdict; this is the live event)."""
        if len(rec.mid_t) < 2 or rec.mid_piece[-1] != rec.mid_piece[-2] or not rec.mid_t[-2] < rec.mid_t[-1]:
            rob.p1_index = len(rec.plant_t)
            return
        t0, t1 = rec.mid_t[-2], rec.mid_t[-1]
        x0, x1 = rec.mid_state[-2][:2], rec.mid_state[-1][:2]
        i0 = rob.p1_index
        ts = np.asarray(rec.plant_t[i0:], dtype=float)
        rob.p1_index = len(rec.plant_t)
        if not len(ts):
            return
        xy = np.asarray(rec.plant_xy[i0:], dtype=float)
        u = np.clip((ts - t0) / (t1 - t0), 0.0, 1.0)[:, None]
        dev = np.max(np.abs(xy - (x0 + u * (x1 - x0))), axis=1)
        bad = np.flatnonzero(dev > self.delta)
        if len(bad):
            k = int(bad[0])
            rob.p1_reported = True
            self._log("/contracts", float(ts[k]), {
                "contract": "P1", "robot": rob.name, "event": "violation", "margin": self.delta - float(dev[k]),
                "detail": f"{rob.name}: |p - T_T(x_m)|_inf = {dev[k] * 1e3:.2f} mm > delta at t = {ts[k]:.2f} s "
                          "(first; live)"})

    def _solve_all(self, t: float) -> list[str]:
        failures = []
        N = self.exp.mpc.horizon
        for rob in self.robots.values():
            n = min(rob.n, N)
            res = rob.mpc.step(rob.mid, rob.effective, n)
            rec = self.record.robots[rob.name]
            rec.solve_t.append(t)
            rec.solve_s.append(float(res.solve_time_s))
            rec.solve_ok.append(bool(res.success))
            self._log_robot(rob.name, "mpc", t, {
                "success": bool(res.success), "solve_time_s": res.solve_time_s, "transition": list(rob.effective),
                "n": n, "cost": res.cost, "reason": res.reason, "state": rob.mid,
                "states": res.states if res.success else [], "inputs": res.inputs if res.success else [],
            })
            if not res.success:
                failures.append(f"{rob.name} {rob.effective[0]}->{rob.effective[1]} (n={n}): {res.reason}")
                self._log("/contracts", t, {"contract": "P2", "robot": rob.name, "event": "violation",
                                            "margin": None, "detail": f"MPC infeasible: {res.reason} (live)"})
                if rob.episode is not None:
                    rob.episode.failures.append((t, res.reason))
                continue
            rob.last = res
            rob.last_t0 = t
            rob.interp.push(t, res.states[:, :2], res.states[:, 2:])
            rob.n += 1
        return failures

    def _complete(self, rob: _Robot) -> bool:
        cj = rob.command[1]
        if not self._in_invariant(cj, rob.mid):
            return False
        return float(union_depth(rob.est[:2], [self.ws.cell(cj)])[0]) >= self.margin - 1e-12

    def _advance_if_complete(self, t: float) -> None:
        ex = self.executor
        if ex is None or not all(self._complete(r) for r in self.robots.values()):
            return
        lap = ex.advance()
        if lap:
            self.record.lap_times.append(t)
        self.record.steps.append((t, ex.index, ex.phase))
        cmds = ex.commands()
        self._log("/plan/step", t, {"index": ex.index, "phase": ex.phase, "lap": self.executor_laps,
                                    "targets": {k: list(v) for k, v in cmds.items()}})
        for rob in self.robots.values():
            self._new_command(rob, t, cmds[rob.name])

    def _new_command(self, rob: _Robot, t: float, command: tuple[str, str]) -> None:
        if rob.episode is not None:
            rob.episode.end = "completed"
            self._close_episode(rob, t)
        rob.command = command
        rob.effective = command
        rob.n = 0
        rec = self.record.robots[rob.name]
        rec.commands.append(Command(t, command[0], command[1]))
        rob.episode = EpisodeBuilder(rob.name, command[0], command[1])
        rec.episodes.append(rob.episode)
        self._step_started = t

    def _close_episode(self, rob: _Robot, t: float) -> None:
        """The state at ``t`` (where the team advanced or replanned) ends the old episode too."""
        ep = rob.episode
        if ep is not None and (not ep.t or ep.t[-1] < t - 1e-12):
            ep.t.append(t)
            ep.states.append(rob.mid.copy())

    def _holds(self, t: float) -> None:
        """Team mutual exclusion: hold a robot whose next cell is still occupied; release wait cycles."""
        if not self.exp.run.exclusive_cells or len(self.robots) < 2:
            return
        moving = {r.name for r in self.robots.values() if r.effective == r.command and r.n > 0}
        hold, released = hold_decisions({r.name: r.command for r in self.robots.values()},
                                        {r.name: r.cell_est for r in self.robots.values()}, moving)
        if released:
            self.record.deadlocks_released += 1
        for rob in self.robots.values():
            if rob.name in hold:
                if rob.effective != (rob.command[0], rob.command[0]):
                    self.record.holds += 1
                    self._set_effective(rob, t, (rob.command[0], rob.command[0]))
            elif rob.effective != rob.command:
                self._set_effective(rob, t, rob.command)

    def _set_effective(self, rob: _Robot, t: float, transition: tuple[str, str]) -> None:
        """What the middle layer is asked to do changes (a hold starts or ends): a new P2 episode."""
        if rob.episode is not None:
            rob.episode.end = "completed"
            self._close_episode(rob, t)
        rob.effective = transition
        rob.n = 0
        rob.episode = EpisodeBuilder(rob.name, transition[0], transition[1])
        self.record.robots[rob.name].episodes.append(rob.episode)

    # -- recovery ----------------------------------------------------------------------------------------
    def _replan(self, t: float, reason: str) -> None:
        self.replans += 1
        self.record.replans.append((t, reason))
        cells = tuple(self.robots[n].cell_est for n in self.names)
        if self.replans > self.exp.run.max_replans:
            self._log_plan(t, "replan", reason, None, cells, f"more than {self.exp.run.max_replans} replans")
            raise _StopRunError("unrecoverable", f"more than {self.exp.run.max_replans} replans (last: {reason})")
        if any(c is None for c in cells):
            self._log_plan(t, "replan", reason, None, cells, "a robot is outside every cell")
            raise _StopRunError("no_plan", f"cannot replan at t = {t:.2f} s: a robot is outside the workspace "
                                f"({reason})")
        try:
            plan = self.c.planner.plan(cells, set(self.history_states) if self.automaton is not None else None)
        except PlanningError as exc:
            self._log_plan(t, "replan", reason, None, cells, str(exc))
            raise _StopRunError("no_plan", f"no plan from {cells} at t = {t:.2f} s: {exc}") from None
        ex = self.executor
        if ex is not None:
            self._laps_before += ex.laps
            self._steps_before += ex.steps_taken
        self.plan = plan
        self.executor = PlanExecutor.from_plan(plan, self.names, cells)
        self._log_plan(t, "replan", reason, plan, cells, None)
        cmds = self.executor.commands()
        for rob in self.robots.values():
            cell = cmds[rob.name][0]
            if not self._in_invariant(cell, rob.mid):
                rec = self.record.robots[rob.name]
                if rec.mid_t and rec.mid_t[-1] < t:
                    # close the old piece with the model's own state at t (P1 judges the plant up to here)
                    rec.mid_t.append(t)
                    rec.mid_state.append(rob.mid.copy())
                    rec.mid_piece.append(rob.piece)
                A, b = self._ero[cell]
                xy = project_into(rob.est[:2], A, b, self._center[cell])
                rob.mid = np.array([xy[0], xy[1], 0.0, 0.0])
                rob.piece += 1
                rob.last = None
            if rob.episode is not None:
                rob.episode.end = "aborted"
                self._close_episode(rob, t)
                rob.episode = None
            self._new_command(rob, t, cmds[rob.name])

    # -- bottom layer (every tracker period) ----------------------------------------------------------
    def _bottom(self, t: float) -> None:
        exp = self.exp
        tc = exp.tracking
        wheel_base, speed_max = tc.wheel_base, tc.wheel_speed_max
        out: dict[str, WheelSpeeds] = {}
        k_ahead = min(exp.run.goto_lookahead, exp.mpc.horizon)
        hardware = self.hardware
        logging = self.log is not None
        robots = self.robots
        recs = self.record.robots
        obs_robots = self._obs.robots
        for name in self.names:
            rob = robots[name]
            if hardware:
                if rob.last is not None:
                    dest = rob.last.states[k_ahead]
                    ref = Reference(t, (float(dest[0]), float(dest[1])))
                else:
                    ref = Reference(t, (float(rob.mid[0]), float(rob.mid[1])))
            else:
                ref = rob.interp.evaluate(t)
            e = rob.est
            rob.vw = vw = self._vw(obs_robots[name])
            state = UnicycleState(float(e[0]), float(e[1]), float(e[2]), vw[0], vw[1])
            cmd = rob.tracker.step(state, ref, t)
            ws = wheels_from_unicycle(cmd.v, cmd.omega, wheel_base=wheel_base, speed_max=speed_max)
            out[name] = ws
            rec = recs[name]
            rec.trk_t.append(t)
            rec.ref_p.append(ref.p)
            rec.ref_dp.append(ref.dp)
            rec.trk_plant.append(rec.plant_xy[-1])
            rec.cmd_v.append(cmd.v)
            rec.cmd_w.append(cmd.omega)
            rec.singular += bool(cmd.singular)
            if logging:
                self._log_robot(name, "reference", t, {"px": ref.p[0], "py": ref.p[1], "vx": ref.dp[0],
                                                       "vy": ref.dp[1], "ax": ref.ddp[0], "ay": ref.ddp[1]})
                self._log_robot(name, "unicycle", t, {"v": cmd.v, "omega": cmd.omega, "a": cmd.a,
                                                      "alpha": cmd.alpha, "singular": bool(cmd.singular)})
                self._log_robot(name, "wheels", t, {"left": ws.left, "right": ws.right})
        self.driver.command(out)

    # -- logging ------------------------------------------------------------------------------------------
    def _log(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.write(topic, t, msg)

    def _log_robot(self, robot: str, kind: str, t: float, msg: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.write_robot(robot, kind, t, msg)

    def _log_plan(self, t: float, event: str, reason: str, plan: Any, cells: Sequence[str | None] | None,
                  error: str | None) -> None:
        entry: dict[str, Any] = {"t": t, "event": event, "reason": reason, "success": plan is not None,
                                 "start_cells": list(cells) if cells is not None else [],
                                 "automaton_states": sorted(self.history_states) if self.automaton else None,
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
        self.record.plans.append({**entry, "plan": plan})
        self._log("/plan", t, {k: v for k, v in entry.items() if k != "t"})

    def _status(self, t: float, wall: float) -> None:
        solves = [s for r in self.record.robots.values() for s in r.solve_s[-20:]]
        ms = 1e3 * float(np.median(solves)) if solves else float("nan")
        goal = self.exp.run.laps if self.exp.run.laps is not None else "-"
        line = (f"t = {t:7.1f} s  lap {self.executor_laps}/{goal}"
                f"  step {self.executor_steps}  cells {'/'.join(str(r.cell_est) for r in self.robots.values())}"
                f"  rtf {t / wall if wall > 0 else 0:.0f}x  mpc {ms:.1f} ms  replans {self.replans}"
                f"  P1 {'broken' if any(r.p1_reported for r in self.robots.values()) else 'ok'}")
        self._log("/status", t, {"event": "progress", "wall_s": wall, "rtf": t / wall if wall > 0 else None,
                                 "lap": self.executor_laps, "step": self.executor_steps, "verdict": None,
                                 "message": None})
        if self.status is not None:
            self.status(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def _final(self, t: float, verdict: str, message: str, wall: float) -> None:
        self._log("/status", t, {"event": "end", "wall_s": wall, "rtf": t / wall if wall > 0 else None,
                                 "lap": self.executor_laps, "step": self.executor_steps, "verdict": verdict,
                                 "message": message})
