r"""What watches the loop: recording, the MCAP log, live contract events, status lines.

The loop (:class:`~hiercon_mj.runtime.hierarchy.Hierarchy`) holds no recording or logging code: at each
stage it notifies its observers through one small protocol, :class:`RunObserver` (every hook a no-op by
default; an observer overrides the ones it needs). Hooks, in the order a period calls them::

    start(run)                                 once, after the stacks are built (run: the Hierarchy)
    sensed(t, tick, samples)                   every estimator tick: per robot (name, observation, x̂, truth)
    cell(t, robot, previous, cell, commanded)  the plant (truth) entered another cell
    team_cells(t, cells)                       ... and the team's (true) configuration changed
    plan(t, entry)                             initial plan, every replan (successful or not)
    step(t, top, lap)                          the team advanced along the plan
    episode(t, robot, transition, state, ended)  the middle layer is asked something new (P2 episodes)
    reinit(t, robot, state_before, piece_before) x_m was re-initialised (closes a P1 piece)
    solved(t, solve)                           one MPC step of one robot
    period(t, stacks)                          end of a period's top + middle layer work (x_m samples)
    controlled(t, robot, ref, cmd, wheels)     one tracker step of one robot
    stopped(t)                                 zero wheel speeds sent (the safe state)
    status(t, wall)                            every ``run.status_period`` wall seconds
    end(t, verdict, message, wall)             the run has ended (also after Ctrl-C or a fault)

:class:`Recorder` keeps the in-memory signals (:class:`~hiercon_mj.runtime.record.RunRecord`) that the
end-of-run monitors read; :class:`LogObserver` writes the run log (topics in :mod:`hiercon_mj.runtime.log`);
:class:`LiveMonitor` writes the first P1/P2/P3 violations to ``/contracts`` as they happen;
:class:`StatusPrinter` prints progress lines.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from hiercon_mj.contracts.monitors import Command
from hiercon_mj.runtime.record import EpisodeBuilder, RunRecord
from hiercon_mj.tracking import unicycle_from_rims


class RunObserver:
    """The observer protocol: every hook is a no-op here (see the module docstring for the order)."""

    #: the stage a loop timer counts this observer's hooks under (:mod:`hiercon_mj.runtime.timing`)
    timing_stage = "monitors"

    def start(self, run: Any) -> None: ...
    def sensed(self, t: float, tick: int, samples: Sequence[tuple[str, Any, np.ndarray, np.ndarray]]) -> None: ...
    def cell(self, t: float, robot: str, previous: str | None, cell: str | None, commanded: bool,
             command: tuple[str, str]) -> None: ...
    def team_cells(self, t: float, cells: tuple[str | None, ...]) -> None: ...
    def plan(self, t: float, entry: dict[str, Any]) -> None: ...
    def step(self, t: float, top: Any, lap: bool) -> None: ...
    def episode(self, t: float, robot: str, transition: tuple[str, str], state: np.ndarray, ended: str | None,
                command: bool) -> None: ...
    def reinit(self, t: float, robot: str, state_before: np.ndarray, piece_before: int) -> None: ...
    def solved(self, t: float, solve: Any) -> None: ...
    def period(self, t: float, stacks: Mapping[str, Any]) -> None: ...
    def controlled(self, t: float, robot: str, ref: Any, cmd: Any, wheels: Any) -> None: ...
    def stopped(self, t: float) -> None: ...
    def status(self, t: float, wall: float) -> None: ...
    def end(self, t: float, verdict: str, message: str, wall: float) -> None: ...


class Observers(RunObserver):
    """Fans every hook out to a list of observers, in order; ``wrap(observer, bound_hook)`` (optional)
    replaces each bound hook first (the loop timer, :mod:`hiercon_mj.runtime.timing`)."""

    def __init__(self, observers: Sequence[RunObserver],
                 wrap: Callable[[RunObserver, Callable[..., None]], Callable[..., None]] | None = None) -> None:
        self.items = list(observers)
        for hook in ("start", "sensed", "cell", "team_cells", "plan", "step", "episode", "reinit", "solved",
                     "period", "controlled", "stopped", "status", "end"):
            targets = [getattr(o, hook) for o in self.items if getattr(type(o), hook) is not getattr(RunObserver, hook)]
            if wrap is not None:
                targets = [wrap(f.__self__, f) for f in targets]
            setattr(self, hook, _fan(targets))


def _fan(targets: list[Callable[..., None]]) -> Callable[..., None]:
    if not targets:
        return lambda *a, **k: None
    if len(targets) == 1:
        return targets[0]

    def call(*args: Any, **kwargs: Any) -> None:
        for f in targets:
            f(*args, **kwargs)

    return call


# -- recording ------------------------------------------------------------------------------------------


class Recorder(RunObserver):
    """The in-memory signals of a run (:attr:`record`), as the end-of-run monitors, metrics and figures read
    them: plant samples every tick, tracker ticks, x_m samples and pieces (P1), episodes (P2), cells (P3)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.record = RunRecord.for_robots(tuple(names))
        self._episodes: dict[str, EpisodeBuilder | None] = {n: None for n in names}
        self._run: Any = None

    def start(self, run: Any) -> None:
        self._run = run

    def sensed(self, t: float, tick: int, samples: Sequence[tuple[str, Any, np.ndarray, np.ndarray]]) -> None:
        recs = self.record.robots
        for name, ro, e, truth in samples:
            rec = recs[name]
            rec.pose_samples += 1
            if ro.pose is None:
                rec.pose_invalid += 1
            rec.plant_t.append(t)
            rec.plant_xy.append((float(truth[0]), float(truth[1])))
            rec.est_xy.append((float(e[0]), float(e[1])))

    def cell(self, t: float, robot: str, previous: str | None, cell: str | None, commanded: bool,
             command: tuple[str, str]) -> None:
        self.record.robots[robot].cells.append((t, cell))

    def team_cells(self, t: float, cells: tuple[str | None, ...]) -> None:
        self.record.team_cells.append((t, cells))

    def plan(self, t: float, entry: dict[str, Any]) -> None:
        self.record.plans.append({k: v for k, v in entry.items() if k != "attempt"})
        if entry.get("attempt"):
            self.record.replans.append((t, entry["reason"]))

    def step(self, t: float, top: Any, lap: bool) -> None:
        if lap:
            self.record.lap_times.append(t)
        self.record.steps.append((t, top.executor.index, top.executor.phase))

    def episode(self, t: float, robot: str, transition: tuple[str, str], state: np.ndarray, ended: str | None,
                command: bool) -> None:
        rec = self.record.robots[robot]
        ep = self._episodes[robot]
        if ep is not None and ended is not None:
            ep.end = ended
            if not ep.t or ep.t[-1] < t - 1e-12:  # the state at t (advance/replan) ends the old episode too
                ep.t.append(t)
                ep.states.append(np.array(state, dtype=float))
        if command:
            rec.commands.append(Command(t, transition[0], transition[1]))
        ep = EpisodeBuilder(robot, transition[0], transition[1])
        rec.episodes.append(ep)
        self._episodes[robot] = ep

    def reinit(self, t: float, robot: str, state_before: np.ndarray, piece_before: int) -> None:
        rec = self.record.robots[robot]
        if rec.mid_t and rec.mid_t[-1] < t:
            # close the old piece with the model's own state at t (P1 judges the plant up to here)
            rec.mid_t.append(t)
            rec.mid_state.append(np.array(state_before, dtype=float))
            rec.mid_heading.append(math.nan)
            rec.mid_piece.append(piece_before)

    def solved(self, t: float, solve: Any) -> None:
        rec = self.record.robots[solve.robot]
        res = solve.result
        rec.solve_t.append(t)
        rec.solve_s.append(float(res.solve_time_s))
        rec.solve_ok.append(bool(res.success))
        if solve.start is not None:
            rec.starts.append(solve.start)
        ep = self._episodes[solve.robot]
        if not res.success and ep is not None:
            ep.failures.append((t, res.reason))

    def period(self, t: float, stacks: Mapping[str, Any]) -> None:
        recs = self.record.robots
        for s in stacks.values():
            rec = recs[s.name]
            rec.mid_t.append(t)
            rec.mid_state.append(s.mid.copy())
            rec.mid_piece.append(s.piece)
            rec.mid_heading.append(float(s.est[2]))
            ep = self._episodes[s.name]
            if ep is not None:
                ep.t.append(t)
                ep.states.append(s.mid.copy())

    def controlled(self, t: float, robot: str, ref: Any, cmd: Any, wheels: Any) -> None:
        rec = self.record.robots[robot]
        rec.trk_t.append(t)
        rec.ref_p.append(ref.p)
        rec.ref_dp.append(ref.dp)
        rec.trk_plant.append(rec.plant_xy[-1])
        rec.cmd_v.append(cmd.v)
        rec.cmd_w.append(cmd.omega)
        rec.singular += bool(cmd.singular)

    def end(self, t: float, verdict: str, message: str, wall: float) -> None:
        """Judge the plant to its last sample: a run that stops inside a period gets the model's own
        prediction x_m(t_k + T) = x[1] of the last solve as the closing sample of each piece."""
        run = self._run
        if run is None:
            return
        self.record.holds = run.top.holds_started if run.top is not None else 0
        self.record.deadlocks_released = run.top.deadlocks_released if run.top is not None else 0
        self.record.settle_holds = run.top.settle_holds if run.top is not None else 0
        self.record.order_holds = run.top.order_holds if run.top is not None else 0
        if run.top is not None:
            top = run.top
            self.record.idle_fraction = top.idle_fraction()
            self.record.team_execution = {
                "requested": top.team_execution, "asynchronous": top.asynchronous,
                "couplings": [c.to_json() for c in top.couplings],
                "precedence_holds": dict(top.precedence_holds), "wait_periods": dict(top.wait_periods)}
        self.record.stray_brakes = sum(s.brakes for s in run.stacks.values())
        self.record.rest_holds = sum(s.rest_holds for s in run.stacks.values())
        for s in run.stacks.values():
            rec = self.record.robots[s.name]
            if not rec.mid_t or not rec.plant_t or rec.plant_t[-1] <= rec.mid_t[-1] + 1e-12:
                continue
            last = s.last
            if last is not None and abs(s.last_t0 - rec.mid_t[-1]) < 1e-9:
                rec.mid_t.append(s.last_t0 + s.period)
                rec.mid_state.append(np.array(last.states[1], dtype=float))
                rec.mid_heading.append(math.nan)
            else:  # no prediction from the last boundary (the solve failed): x_m holds its last value
                rec.mid_t.append(rec.plant_t[-1])
                rec.mid_state.append(rec.mid_state[-1].copy())
                rec.mid_heading.append(math.nan)
            rec.mid_piece.append(rec.mid_piece[-1])


# -- the run log -----------------------------------------------------------------------------------------


class LogObserver(RunObserver):
    """Writes the run log (topics and fields: :mod:`hiercon_mj.runtime.log`).

    Args:
        log: a :class:`~hiercon_mj.runtime.log.RunLogWriter` (or anything with ``write``/``write_robot``).
        pose_every: write the pose topics every this many estimator ticks.
        wheel_base: L [m] (the estimate's (v, ω) from the measured wheel speeds).
    """

    timing_stage = "log"

    def __init__(self, log: Any, *, pose_every: int, wheel_base: float) -> None:
        self.log = log
        self.pose_every = max(1, int(pose_every))
        self.wheel_base = float(wheel_base)
        self._run: Any = None

    def start(self, run: Any) -> None:
        self._run = run
        self.log.write("/run/info", 0.0, run.info())

    def _write_robots(self, t: float, messages: list[tuple[str, str, dict[str, Any]]]) -> None:
        """One tick's robot messages: the writer's batch ``write_robots`` where it has one, else one by one."""
        many = getattr(self.log, "write_robots", None)
        if many is not None:
            many(t, messages)
            return
        for robot, kind, message in messages:
            self.log.write_robot(robot, kind, t, message)

    def sensed(self, t: float, tick: int, samples: Sequence[tuple[str, Any, np.ndarray, np.ndarray]]) -> None:
        if tick % self.pose_every:
            return
        truth_on = self._run.has_truth
        wheel_base = self.wheel_base
        messages: list[tuple[str, str, dict[str, Any]]] = []
        add = messages.append
        for name, ro, e, truth in samples:
            ws = ro.wheel_speeds
            v, w = unicycle_from_rims(float(ws[0]), float(ws[1]), wheel_base=wheel_base)
            if truth_on:
                add((name, "pose_true", {"x": truth[0], "y": truth[1], "theta": truth[2]}))
            p = ro.pose
            odom = ro.odometry
            if p is None:
                observed = {"valid": False, "x": None, "y": None, "theta": None}
            else:
                observed = {"valid": True, "x": p[0], "y": p[1], "theta": p[2]}
            observed.update(pose_time=ro.pose_time, odom_x=odom[0], odom_y=odom[1], odom_theta=odom[2],
                            wheel_left=ws[0], wheel_right=ws[1])
            add((name, "pose_observed", observed))
            add((name, "estimate", {"x": e[0], "y": e[1], "theta": e[2], "v": v, "omega": w}))
        self._write_robots(t, messages)

    def cell(self, t: float, robot: str, previous: str | None, cell: str | None, commanded: bool,
             command: tuple[str, str]) -> None:
        self.log.write_robot(robot, "cell", t, {"previous": previous, "cell": cell, "commanded": commanded})

    def plan(self, t: float, entry: dict[str, Any]) -> None:
        self.log.write("/plan", t, {k: v for k, v in entry.items() if k not in ("t", "plan", "attempt")})

    def step(self, t: float, top: Any, lap: bool) -> None:
        ex = top.executor
        self.log.write("/plan/step", t, {"index": ex.index, "phase": ex.phase, "lap": top.laps,
                                         "targets": {k: list(v) for k, v in ex.commands().items()}})

    def solved(self, t: float, solve: Any) -> None:
        res = solve.result
        self.log.write_robot(solve.robot, "mpc", t, {
            "success": bool(res.success), "solve_time_s": res.solve_time_s, "transition": list(solve.transition),
            "n": solve.n, "cost": res.cost, "reason": res.reason, "state": solve.state,
            "states": res.states if res.success else [], "inputs": res.inputs if res.success else [],
        })

    def controlled(self, t: float, robot: str, ref: Any, cmd: Any, wheels: Any) -> None:
        p, dp, ddp = ref.p, ref.dp, ref.ddp
        self._write_robots(t, [
            (robot, "reference", {"px": p[0], "py": p[1], "vx": dp[0], "vy": dp[1], "ax": ddp[0], "ay": ddp[1]}),
            (robot, "unicycle", {"v": cmd.v, "omega": cmd.omega, "a": cmd.a, "alpha": cmd.alpha,
                                 "singular": bool(cmd.singular)}),
            (robot, "wheels", {"left": wheels.left, "right": wheels.right}),
        ])

    def stopped(self, t: float) -> None:
        for name in self._run.names:
            self.log.write_robot(name, "wheels", t, {"left": 0.0, "right": 0.0})

    def status(self, t: float, wall: float) -> None:
        run = self._run
        self.log.write("/status", t, {"event": "progress", "wall_s": wall, "rtf": t / wall if wall > 0 else None,
                                      "lap": run.laps, "step": run.steps, "verdict": None, "message": None})

    def end(self, t: float, verdict: str, message: str, wall: float) -> None:
        run = self._run
        self.log.write("/status", t, {"event": "end", "wall_s": wall, "rtf": t / wall if wall > 0 else None,
                                      "lap": run.laps if run is not None else 0,
                                      "step": run.steps if run is not None else 0, "verdict": verdict,
                                      "message": message})


# -- live contract events --------------------------------------------------------------------------------


class LiveMonitor(RunObserver):
    """The first violations as they happen, to ``/contracts`` (the end-of-run monitors give the verdicts):
    P1 on each closed mid-level segment (first per robot), P3 on every uncommanded cell, P2 on every
    infeasible MPC. Reads the :class:`Recorder`'s signals.
    """

    def __init__(self, log: Any, recorder: Recorder, *, delta: float) -> None:
        self.log = log
        self.record = recorder.record
        self.delta = float(delta)
        self.p1_reported: dict[str, bool] = {}
        self._p1_index: dict[str, int] = {}

    def start(self, run: Any) -> None:
        self.p1_reported = {n: False for n in run.names}
        self._p1_index = {n: 0 for n in run.names}

    @property
    def p1_broken(self) -> bool:
        """Whether any robot's P1 broke so far."""
        return any(self.p1_reported.values())

    def cell(self, t: float, robot: str, previous: str | None, cell: str | None, commanded: bool,
             command: tuple[str, str]) -> None:
        if not commanded and self.log is not None:
            self.log.write("/contracts", t, {
                "contract": "P3", "robot": robot, "event": "violation", "margin": None,
                "detail": f"{robot} entered {cell or 'no cell'} under command {command[0]}->{command[1]} (live)"})

    def solved(self, t: float, solve: Any) -> None:
        res = solve.result
        if not res.success and self.log is not None:
            self.log.write("/contracts", t, {"contract": "P2", "robot": solve.robot, "event": "violation",
                                             "margin": None, "detail": f"MPC infeasible: {res.reason} (live)"})

    def period(self, t: float, stacks: Mapping[str, Any]) -> None:
        for name in stacks:
            if not self.p1_reported[name]:
                self._p1(name, self.record.robots[name])

    def _p1(self, name: str, rec: Any) -> None:
        if len(rec.mid_t) < 2 or rec.mid_piece[-1] != rec.mid_piece[-2] or not rec.mid_t[-2] < rec.mid_t[-1]:
            self._p1_index[name] = len(rec.plant_t)
            return
        t0, t1 = rec.mid_t[-2], rec.mid_t[-1]
        x0, x1 = rec.mid_state[-2][:2], rec.mid_state[-1][:2]
        i0 = self._p1_index[name]
        ts = np.asarray(rec.plant_t[i0:], dtype=float)
        self._p1_index[name] = len(rec.plant_t)
        if not len(ts):
            return
        xy = np.asarray(rec.plant_xy[i0:], dtype=float)
        u = np.clip((ts - t0) / (t1 - t0), 0.0, 1.0)[:, None]
        dev = np.max(np.abs(xy - (x0 + u * (x1 - x0))), axis=1)
        bad = np.flatnonzero(dev > self.delta)
        if len(bad):
            k = int(bad[0])
            self.p1_reported[name] = True
            if self.log is not None:
                self.log.write("/contracts", float(ts[k]), {
                    "contract": "P1", "robot": name, "event": "violation", "margin": self.delta - float(dev[k]),
                    "detail": f"{name}: |p - T_T(x_m)|_inf = {dev[k] * 1e3:.2f} mm > delta at t = {ts[k]:.2f} s "
                              "(first; live)"})


# -- status lines ----------------------------------------------------------------------------------------


class StatusPrinter(RunObserver):
    """A progress line every ``run.status_period`` wall seconds, to ``sink`` (default: stderr)."""

    def __init__(self, sink: Callable[[str], None] | None, live: LiveMonitor | None, recorder: Recorder) -> None:
        self.sink = sink
        self.live = live
        self.record = recorder.record
        self._run: Any = None

    def start(self, run: Any) -> None:
        self._run = run

    def status(self, t: float, wall: float) -> None:
        run = self._run
        solves = [s for r in self.record.robots.values() for s in r.solve_s[-20:]]
        ms = 1e3 * float(np.median(solves)) if solves else float("nan")
        goal = run.exp.run.laps if run.exp.run.laps is not None else "-"
        broken = self.live is not None and self.live.p1_broken
        line = (f"t = {t:7.1f} s  lap {run.laps}/{goal}"
                f"  step {run.steps}  cells {'/'.join(str(s.cell_est) for s in run.stacks.values())}"
                f"  rtf {t / wall if wall > 0 else 0:.0f}x  mpc {ms:.1f} ms  replans {run.replans}"
                f"  P1 {'broken' if broken else 'ok'}")
        if self.sink is not None:
            self.sink(line)
        else:
            print(line, file=sys.stderr, flush=True)
