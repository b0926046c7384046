"""``hiercon bench fullstack``: real-time factor of the whole hierarchy on MuJoCo vs bare physics.

For ``thesis_ch7`` (one robot; also with the estimator at 20 Hz), ``team3``, ``team5`` and ``team10`` (three,
five and ten robots: the cost as the team grows): ours = the
full stack — planner events, MPC every T, interpolator + tracker every tracker period, estimator,
contract signal recording, MuJoCo driver — over one lap (``quick``: 10 s of simulated time); baseline =
bare ``mujoco.mj_step(model, data, nstep)`` on the same compiled arena (same robots, same timestep) over
the same simulated time, constant controls, in the same process. The layers are built (sets, planner,
MPC matrices) before the clock starts, and one untimed logged run per scenario warms up what they build
lazily on their first run (without it the first timed run, the unlogged one, paid for it).

Rows: ``scenario``, ``robots``, ``sim_s``, ``rtf`` (simulated s per wall s, full stack without a log),
``overhead`` (full stack wall / bare physics wall), ``rtf_logged`` / ``overhead_logged`` (the same with the
MCAP log written, as ``hiercon run`` does: with the Foxglove topics and the sample tables),
``rtf_logged_base`` / ``overhead_logged_base`` (logged without those two: ``run.foxglove = false``,
``run.tables = "none"``), ``foxglove_tables_cost`` (their share: logged wall / base-logged wall - 1),
``bare_rtf``, ``driver_overhead`` (the MuJoCo driver alone, driven at the loop's period with constant
commands / bare physics), ``layers_overhead`` (full stack / driver alone: what the hierarchy adds) and
``repetitions`` (medians over interleaved repetitions: 5; ``quick``: 1). The floor (:func:`tick_budget`):
``tick_us`` (µs per control tick of bare physics, the minimal closed loop — the driver alone — split into its
``mj_step`` time and its Python, and the full stack without / with the log), ``stage_us`` (the timed run's
stages in µs per tick), ``floor_overhead`` (the minimal loop / bare physics: what no work on the layers can
go below; the loop of ``driver_overhead``, from the medians in µs per tick), ``floor_physics_overhead``
(the same arena's physics with the robots driving / at rest, as the bare baseline holds them),
``run_physics_overhead`` (the timed run's ``mj_step`` time / bare physics) and ``floor_layers_overhead``
(the loop with free monitors and log / bare physics).
Goal: ``rtf >= 50`` for one robot and ``overhead <= 2``. The overhead includes the MuJoCo driver's own
per-tick work (radio byte, latency queue, pose sampling, odometry); ``overhead ≈ driver_overhead ×
layers_overhead`` separates the two.

On a shared machine the wall clock also counts the time the process waited for a core: ``rtf_cpu``,
``rtf_logged_cpu``, ``bare_rtf_cpu``, ``overhead_cpu`` and ``overhead_logged_cpu`` are the same figures
from the process's CPU time (every thread: the log's writer thread too) over the loop / the bare stepping.

**CPU time of the loop's thread** (``*_thread``, issue 30): the figures to read on a busy machine. Each run
kind is timed by ``time.thread_time`` on the thread that runs it (the loop's, the bare stepping's, the
replay's: all the calling thread), so neither other processes nor the log's writer thread count; the
writer's CPU is reported on its own, ``log_writer_us`` (process − loop thread CPU of the logged run, µs per
tick): on an idle second core it runs beside the loop and does not slow it, which ``process_time`` would
hide by adding it in. The rounds run every kind in turn (stack, logged, logged base, bare at rest,
driving replay, driver loop, its replay, timed runs), ``repetitions`` times (5; ``quick``: 1); each ratio
is taken within a round and reported as the median over rounds, ``spread`` holds its [min, max].
Baselines: ``bare_rtf_thread`` (robots at rest, as ``bare_rtf``) and ``bare_driving_rtf_thread`` — the
*driving* baseline: the warm-up run's own ``mj_step`` calls recorded (:func:`record_physics`: ``ctrl``
and step count per call) and replayed open loop into bare MuJoCo (:func:`replay`, bit-identical ``qpos``),
i.e. the physics of the robots as the stack drives them with no Python around it (``bare_driving_rtf``:
the same by the wall clock). Ratios: ``overhead_thread`` / ``overhead_logged_thread`` /
``overhead_logged_base_thread`` (against the robots at rest), ``overhead_driving_thread`` /
``overhead_logged_driving_thread`` (against the driving baseline: the stack's own cost),
``driving_physics_overhead_thread`` (driving / at rest: the part of every at-rest overhead that is physics),
``foxglove_tables_cost_thread``, ``driver_overhead_thread`` (the driver loop / at rest),
``layers_overhead_thread`` (stack / driver loop), ``timer_cost_thread`` (a thread-clock-timed logged run
over the untimed one, −1; ``timer_call_us_thread``: what one timed call costs the thread clock, µs,
measured by :func:`timer_call_cost` and taken back out of the stages by :func:`thread_stages`). The floor
in thread CPU: ``tick_us_thread`` (as ``tick_us``, plus
``bare_driving``; ``floor_physics`` is the driver loop's own commands replayed, ``floor_python`` the rest),
``stage_us_thread`` (a :class:`~hiercon_mj.runtime.timing.LoopTimer` on the thread clock; ``physics`` is
the driving replay's CPU, the rest of the driver stays ``driver``), ``floor_overhead_thread``,
``floor_physics_overhead_thread``, ``run_physics_overhead_thread`` (= driving / at rest) and
``floor_layers_overhead_thread``.

Where the time goes: ``time_fractions`` {physics, driver, sense, top, middle, bottom, monitors, log, other}
are the shares of the loop's wall time of one more logged run per repetition, timed by a
:class:`~hiercon_mj.runtime.timing.LoopTimer` (stages in :mod:`hiercon_mj.runtime.timing`; medians per
stage, so they need not add up to exactly 1); ``timer_cost`` is that run's wall over the untimed logged
one, minus 1 (what the timers themselves cost). The bench also reports the machine's load average before
and after (``load_average``). ``hiercon bench fullstack --figure PATH`` draws rtf (full stack, logged,
bare physics) against the number of robots (:func:`figure`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from hiercon_mj.bench import BenchResult, median
from hiercon_mj.experiment import Experiment
from hiercon_mj.runtime.setup import Components

#: (row name, experiment file, dotted overrides). ``thesis_ch7/est20Hz`` runs the estimator (and so the
#: loop tick and the monitors' plant samples) at the tracker's 20 Hz, the thesis's ch. 7 rates, instead of
#: at the 100 Hz pose source.
SCENARIOS: tuple[tuple[str, str, dict[str, object]], ...] = (
    ("thesis_ch7", "thesis_ch7", {}),
    ("thesis_ch7/est20Hz", "thesis_ch7", {"run.estimator_period": 0.05}),
    ("team3", "team3", {}),
    ("team5", "team5", {}),
    ("team10", "team10", {}),
)


@dataclasses.dataclass
class PhysicsRecording:
    """Every ``mj_step`` call one run's MuJoCo driver made, to replay open loop into bare MuJoCo.

    Attributes:
        model: the run's compiled model (its knobs applied: what the driver stepped).
        start: a copy of the run's ``MjData`` just before its first ``mj_step`` call.
        ctrl: ``(calls, nu)`` the ``ctrl`` each call stepped with (the run's own wheel commands, after the
            radio, latency, noise and clipping) [rad/s].
        nstep: ``(calls,)`` physics steps per call.
        qpos: ``(calls, nq)`` ``qpos`` after each call (what a replay must reproduce).
    """

    model: mujoco.MjModel
    start: mujoco.MjData
    ctrl: np.ndarray
    nstep: np.ndarray
    qpos: np.ndarray

    @property
    def steps(self) -> int:
        """Physics steps in all."""
        return int(self.nstep.sum())


class _StepRecorder:
    """Stands in for the ``mujoco`` module inside :mod:`hiercon_mj.drivers.mujoco` while a run is recorded:
    ``mj_step`` is the real one plus a copy of ``ctrl`` before and ``qpos`` after; everything else is
    MuJoCo's own."""

    def __init__(self) -> None:
        self.model: mujoco.MjModel | None = None
        self.start: mujoco.MjData | None = None
        self.ctrl: list[np.ndarray] = []
        self.nstep: list[int] = []
        self.qpos: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(mujoco, name)

    def mj_step(self, m: mujoco.MjModel, d: mujoco.MjData, nstep: int = 1) -> None:
        if self.model is None:
            self.model, self.start = m, mujoco.MjData(m)
            mujoco.mj_copyData(self.start, m, d)
        elif m is not self.model:
            raise RuntimeError("a recorded run stepped two models (one driver per recording)")
        self.ctrl.append(d.ctrl.copy())
        self.nstep.append(int(nstep))
        mujoco.mj_step(m, d, nstep=nstep)
        self.qpos.append(d.qpos.copy())


@contextlib.contextmanager
def record_physics() -> Iterator[list[PhysicsRecording]]:
    """Record every ``mj_step`` call of the MuJoCo drivers run inside the block; the yielded list holds the
    :class:`PhysicsRecording` once the block ends. Not for timed runs (each call copies ``ctrl`` and
    ``qpos``)."""
    from hiercon_mj.drivers import mujoco as driver_module

    rec = _StepRecorder()
    out: list[PhysicsRecording] = []
    real = driver_module.mujoco
    driver_module.mujoco = rec  # type: ignore[assignment]
    try:
        yield out
    finally:
        driver_module.mujoco = real
    if rec.model is None or rec.start is None:
        raise RuntimeError("nothing was recorded: no MuJoCo driver stepped inside record_physics()")
    nu, nq = rec.model.nu, rec.model.nq
    out.append(PhysicsRecording(rec.model, rec.start, np.array(rec.ctrl, dtype=float).reshape(-1, nu),
                                np.array(rec.nstep, dtype=np.int64), np.array(rec.qpos, dtype=float).reshape(-1, nq)))


def replay(rec: PhysicsRecording, *, keep_qpos: bool = False) -> tuple[float, float, np.ndarray | None]:
    """(wall s, CPU s of this thread, ``(calls, nq)`` qpos after each call or ``None``) of the recorded wheel
    commands replayed open loop into bare MuJoCo: from a copy of the recorded start, per call ``ctrl[:] =``
    and one ``mj_step(nstep)`` — the physics of the robots as the run drove them, with no driver Python
    (one ``ctrl`` write and one call per control interval). Same commands, same model, same start: the
    same ``qpos`` bit for bit (``tests/test_bench_fullstack.py`` checks)."""
    m = rec.model
    d = mujoco.MjData(m)
    mujoco.mj_copyData(d, m, rec.start)
    ctrl, step = d.ctrl, mujoco.mj_step
    rows, counts = list(rec.ctrl), rec.nstep.tolist()
    out = np.empty_like(rec.qpos) if keep_qpos else None
    t0, c0 = time.perf_counter(), time.thread_time()
    if out is None:
        for u, k in zip(rows, counts, strict=True):
            ctrl[:] = u
            step(m, d, nstep=k)
    else:
        for i, (u, k) in enumerate(zip(rows, counts, strict=True)):
            ctrl[:] = u
            step(m, d, nstep=k)
            out[i] = d.qpos
    return time.perf_counter() - t0, time.thread_time() - c0, out


def _bare(exp: Experiment, components: Components, sim_s: float) -> tuple[float, float, float]:
    """(wall s, process CPU s, thread CPU s) of bare mj_step over ``sim_s`` on the scenario's arena, the
    robots at rest (mid-range controls)."""
    from hiercon_mj.runtime.setup import make_driver, start_poses

    drv = make_driver(exp, components.workspace, "mujoco")
    try:
        drv.reset(poses=start_poses(exp), seed=0)
        m, d = drv.model, drv.data
        d.ctrl[:] = 0.5 * (m.actuator_ctrlrange[:, 0] + m.actuator_ctrlrange[:, 1]) if m.nu else 0.0
        nstep = max(1, round(sim_s / m.opt.timestep))
        chunk = 1000
        t0, c0, h0 = time.perf_counter(), time.process_time(), time.thread_time()
        done = 0
        while done < nstep:
            k = min(chunk, nstep - done)
            mujoco.mj_step(m, d, nstep=k)
            done += k
        return time.perf_counter() - t0, time.process_time() - c0, time.thread_time() - h0
    finally:
        drv.close()


def _driver_only(exp: Experiment, components: Components, sim_s: float, period: float) -> tuple[float, float, float]:
    """(wall s, s in ``mj_step``, thread CPU s) of the driver alone over ``sim_s``: observe / command / wait_until every
    ``period`` (what the loop asks of the driver, with constant wheel speeds and no layers: the minimal
    closed loop, the floor of the full stack); the physics part is MuJoCo's own step timer."""
    from hiercon_mj.drivers.base import WheelSpeeds
    from hiercon_mj.runtime.setup import make_driver, start_poses

    drv = make_driver(exp, components.workspace, "mujoco")
    try:
        drv.reset(poses=start_poses(exp), seed=0)
        cmd = {n: WheelSpeeds(0.02, 0.025) for n in drv.robot_names}
        steps = round(sim_s / period)
        step_timer = drv.data.timer[int(mujoco.mjtTimer.mjTIMER_STEP)]
        p0 = float(step_timer.duration)
        t0, c0 = time.perf_counter(), time.thread_time()
        for k in range(steps):
            drv.observe()
            drv.command(cmd)
            drv.wait_until((k + 1) * period)
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        return wall, float(step_timer.duration) - p0, cpu
    finally:
        drv.close()


def _full(exp: Experiment, components: Components, *, log: bool, extras: bool = True,
          timer: Any = None) -> tuple[float, float, str, float, float]:
    """(simulated s, wall s of the loop, verdict, process CPU s of the loop, CPU s of the loop's thread) of
    one full-stack run; ``extras = False``
    logs without the Foxglove topics (``run.foxglove``) and the sample tables (``run.tables``); ``timer``: a
    :class:`~hiercon_mj.runtime.timing.LoopTimer` splitting the loop's time into stages."""
    from hiercon_mj.runtime.runner import run_experiment

    if not extras:
        exp = exp.replace(run=dataclasses.replace(exp.run, foxglove=False, tables="none"))
    if log:
        with tempfile.TemporaryDirectory() as tmp:
            res = run_experiment(exp, out_dir=Path(tmp) / "run", components=components, figures=False,
                                 status=lambda line: None, timer=timer)
    else:
        res = run_experiment(exp, out_dir=None, components=components, figures=False, status=lambda line: None,
                             timer=timer)
    o = res.outcome
    return o.t_end, o.wall_s, o.verdict, o.cpu_s, o.thread_cpu_s


#: the stages of the loop without the monitors and the log (what :func:`tick_budget`'s layers floor adds up)
LAYER_STAGES: tuple[str, ...] = ("physics", "driver", "sense", "top", "middle", "bottom")


def tick_budget(*, period: float, bare: tuple[float, float], floor: tuple[float, float, float],
                stack: tuple[float, float], stack_logged: tuple[float, float],
                stages: tuple[dict[str, float], float]) -> dict[str, Any]:
    """Microseconds per control tick (``period`` [s], the estimator's) of each loop, and the floors.

    Each argument is (wall s, simulated s) of one kind of run (``floor``: (wall s, s in ``mj_step``,
    simulated s) of the minimal closed loop; ``stages``: (a :class:`~hiercon_mj.runtime.timing.LoopTimer`'s
    seconds per stage, simulated s) of the timed logged run). Returns ``tick_us`` {bare: bare physics,
    floor: the minimal loop, floor_physics: its ``mj_step`` time (robots driving, where the bare baseline
    holds them still), floor_python: the driver's own Python per tick, stack / stack_logged: the full stack
    without / with the log}, ``stage_us`` (stage → µs per tick), ``floor_overhead`` (minimal loop / bare
    physics: no layer can take the full stack below it), ``floor_physics_overhead`` (the driven robots'
    physics / bare: the part of the floor that is physics), ``run_physics_overhead`` (the timed run's own
    ``mj_step`` time / bare: the physics of the robots as the stack drives them, before any Python) and
    ``floor_layers_overhead`` (the stages in :data:`LAYER_STAGES`, i.e. the loop with free monitors and
    log, / bare physics)."""

    def us(seconds: float, sim_s: float) -> float:
        return 1e6 * seconds * period / sim_s if sim_s > 0 else float("nan")

    bare_us = us(*bare)
    floor_wall, floor_physics, floor_sim = floor
    tick_us = {"bare": bare_us, "floor": us(floor_wall, floor_sim), "floor_physics": us(floor_physics, floor_sim),
               "floor_python": us(floor_wall - floor_physics, floor_sim), "stack": us(*stack),
               "stack_logged": us(*stack_logged)}
    seconds, stage_sim = stages
    stage_us = {k: us(v, stage_sim) for k, v in seconds.items()}
    layers_us = sum(stage_us.get(k, 0.0) for k in LAYER_STAGES)
    return {"tick_us": tick_us, "stage_us": stage_us, "floor_overhead": tick_us["floor"] / bare_us,
            "floor_physics_overhead": tick_us["floor_physics"] / bare_us,
            "run_physics_overhead": stage_us.get("physics", float("nan")) / bare_us,
            "floor_layers_overhead": layers_us / bare_us}


def timer_call_cost(*, calls: int = 20000) -> float:
    """Thread CPU seconds one call timed by a ``"thread"`` :class:`~hiercon_mj.runtime.timing.LoopTimer`
    costs beyond the call itself (its two thread-clock reads, each a system call: about 2.5 µs on a KVM
    guest, against 0.4 µs for ``perf_counter``, and the wrapper's Python): ``calls`` wrapped no-op calls
    less as many plain ones, on this thread, per call (0 at least)."""
    from hiercon_mj.runtime.timing import LoopTimer

    def noop() -> None:
        return None

    timed = LoopTimer(clock="thread").wrap(noop, "other")
    c0 = time.thread_time()
    for _ in range(calls):
        timed()
    c1 = time.thread_time()
    for _ in range(calls):
        noop()
    c2 = time.thread_time()
    return max(0.0, ((c1 - c0) - (c2 - c1)) / calls)


def thread_stages(seconds: dict[str, float], calls: dict[str, int], *, per_call: float,
                  untimed: float) -> dict[str, float]:
    """A thread-clock :class:`~hiercon_mj.runtime.timing.LoopTimer`'s stage seconds less its own cost:
    ``per_call`` [s] (:func:`timer_call_cost`) for each of a stage's timed calls; ``other`` is what remains
    of ``untimed`` [s], the loop thread's CPU of the same run untimed. Returns stage → seconds (none below
    0; approximate: part of a call's cost falls on the stage around it, charged here to the call's own)."""
    out = {k: max(0.0, v - per_call * calls.get(k, 0)) for k, v in seconds.items() if k != "other"}
    out["other"] = max(0.0, untimed - sum(out.values()))
    return {k: out[k] for k in seconds}


def _ratios(rounds: list[dict[str, float]]) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Median and [min, max] over the rounds of each per-round figure."""
    keys = rounds[0].keys()
    return ({k: median([r[k] for r in rounds]) for k in keys},
            {k: [min(r[k] for r in rounds), max(r[k] for r in rounds)] for k in keys})


def measure(name: str, exp: Experiment, *, reps: int) -> dict[str, Any]:
    """One scenario's row (see the module docstring): ``reps`` interleaved rounds of every run kind.

    ``exp`` is the scenario with its run options set (driver ``mujoco``, laps or duration)."""
    from hiercon_mj.runtime.setup import build_components
    from hiercon_mj.runtime.timing import STAGES, LoopTimer

    if reps < 1:
        raise ValueError(f"`reps` must be >= 1, got {reps!r}")
    comps = build_components(exp)
    period = float(exp.run.estimator_period or exp.sim.observation_period)
    with record_physics() as recorded:  # warm-up, untimed: what the layers build lazily; the run's commands
        sim_w, _, _, _, _ = _full(exp, comps, log=True)
    driving = recorded[0]
    with record_physics() as recorded:
        _driver_only(exp, comps, sim_w, period)
    floor_rec = recorded[0]
    walls, walls_l, walls_b, bares, drivers, drivers_physics, walls_t = [], [], [], [], [], [], []
    stage_s: dict[str, list[float]] = {k: [] for k in STAGES}
    stage_c: dict[str, list[float]] = {k: [] for k in STAGES}
    call_us: list[float] = []  # µs a thread-clock-timed call costs the timed run (its two clock reads)
    cpus, cpus_l, cpus_bare = [], [], []
    fractions: dict[str, list[float]] = {k: [] for k in STAGES}
    rounds: list[dict[str, float]] = []  # per round: loop-thread CPU s per simulated s of each run kind
    drive_walls = []
    for _ in range(reps):  # interleaved, so a load change on the machine hits all of them alike
        sim_s, wall, verdict, cpu, th = _full(exp, comps, log=False)
        sim_l, wall_l, _, cpu_l, th_l = _full(exp, comps, log=True)
        sim_b, wall_b, _, _, th_b = _full(exp, comps, log=True, extras=False)
        cpus.append(cpu / sim_s)
        cpus_l.append(cpu_l / sim_l)
        walls.append(wall)
        walls_l.append(wall_l)
        walls_b.append(wall_b)
        bare_wall, bare_cpu, bare_th = _bare(exp, comps, sim_s)
        bares.append(bare_wall)
        cpus_bare.append(bare_cpu / sim_s)
        drive_wall, drive_th, _ = replay(driving)
        drive_walls.append(drive_wall)
        drv_wall, drv_physics, drv_th = _driver_only(exp, comps, sim_s, period)
        drivers.append(drv_wall)
        drivers_physics.append(drv_physics)
        _, floor_phys_th, _ = replay(floor_rec)
        timer = LoopTimer()
        sim_t, wall_t, _, _, _ = _full(exp, comps, log=True, timer=timer)
        walls_t.append((wall_t / sim_t) / (wall_l / sim_l))
        for k, v in timer.fractions().items():
            fractions[k].append(v)
        for k in STAGES:
            stage_s[k].append(timer.seconds[k])
        ctimer = LoopTimer(clock="thread")
        ctimer.physics_s = drive_th  # the recorded run is this run (same seed, same commands: checked below)
        sim_c, _, _, _, th_c = _full(exp, comps, log=True, timer=ctimer)
        if abs(sim_c - sim_w) > 1e-9 or abs(sim_s - sim_w) > 1e-9:
            raise RuntimeError(f"{name}: runs of one scenario differ in length ({sim_w} s recorded, {sim_s} s,"
                               f" {sim_c} s): the replayed commands would not be this run's")
        per_call = timer_call_cost()
        for k, v in thread_stages(ctimer.seconds, ctimer.calls, per_call=per_call, untimed=th_l).items():
            stage_c[k].append(v)
        call_us.append(1e6 * per_call)
        drive_sim = driving.steps * driving.model.opt.timestep
        floor_sim = floor_rec.steps * floor_rec.model.opt.timestep
        rounds.append({
            "stack": th / sim_s, "stack_logged": th_l / sim_l, "stack_logged_base": th_b / sim_b,
            "bare": bare_th / sim_s, "bare_driving": drive_th / drive_sim, "floor": drv_th / sim_s,
            "floor_physics": floor_phys_th / floor_sim, "timed": th_c / sim_c,
            "writer": (cpu_l - th_l) / sim_l,
        })
    wall, wall_l, wall_b = median(walls), median(walls_l), median(walls_b)
    bare, drv = median(bares), median(drivers)
    drive_wall = median(drive_walls) * sim_s / (driving.steps * driving.model.opt.timestep)
    per_round = [{
        "rtf_thread": 1.0 / r["stack"], "rtf_logged_thread": 1.0 / r["stack_logged"],
        "rtf_logged_base_thread": 1.0 / r["stack_logged_base"], "bare_rtf_thread": 1.0 / r["bare"],
        "bare_driving_rtf_thread": 1.0 / r["bare_driving"],
        "overhead_thread": r["stack"] / r["bare"], "overhead_logged_thread": r["stack_logged"] / r["bare"],
        "overhead_logged_base_thread": r["stack_logged_base"] / r["bare"],
        "overhead_driving_thread": r["stack"] / r["bare_driving"],
        "overhead_logged_driving_thread": r["stack_logged"] / r["bare_driving"],
        "driving_physics_overhead_thread": r["bare_driving"] / r["bare"],
        "foxglove_tables_cost_thread": r["stack_logged"] / r["stack_logged_base"] - 1.0,
        "driver_overhead_thread": r["floor"] / r["bare"], "layers_overhead_thread": r["stack"] / r["floor"],
        "timer_cost_thread": r["timed"] / r["stack_logged"] - 1.0,
        "timer_call_us_thread": 0.0,
        "log_writer_us": 1e6 * r["writer"] * period,
    } for r in rounds]
    for r, c in zip(per_round, call_us, strict=True):
        r["timer_call_us_thread"] = c
    cpu_fields, spread = _ratios(per_round)
    med = {k: median([r[k] for r in rounds]) for k in rounds[0]}
    budget_thread = tick_budget(
        period=period, bare=(med["bare"], 1.0), floor=(med["floor"], med["floor_physics"], 1.0),
        stack=(med["stack"], 1.0), stack_logged=(med["stack_logged"], 1.0),
        stages=({k: median(v) for k, v in stage_c.items()}, sim_c))
    budget_thread["tick_us"]["bare_driving"] = 1e6 * med["bare_driving"] * period
    budget_thread["run_physics_overhead"] = med["bare_driving"] / med["bare"]
    return {
        "scenario": name,
        "robots": len(exp.robots),
        "sim_s": sim_s,
        "verdict": verdict,
        "rtf": sim_s / wall,
        "overhead": wall / bare,
        "rtf_logged": sim_l / wall_l,
        "overhead_logged": (wall_l / sim_l) / (bare / sim_s),
        "rtf_logged_base": sim_b / wall_b,
        "overhead_logged_base": (wall_b / sim_b) / (bare / sim_s),
        "foxglove_tables_cost": (wall_l / sim_l) / (wall_b / sim_b) - 1.0,
        "bare_rtf": sim_s / bare,
        "bare_driving_rtf": sim_s / drive_wall,
        "overhead_logged_driving": (wall_l / sim_l) / (drive_wall / sim_s),
        "driver_overhead": drv / bare,
        "layers_overhead": wall / drv,
        "rtf_cpu": 1.0 / median(cpus),
        "rtf_logged_cpu": 1.0 / median(cpus_l),
        "bare_rtf_cpu": 1.0 / median(cpus_bare),
        "overhead_cpu": median(cpus) / median(cpus_bare),
        "overhead_logged_cpu": median(cpus_l) / median(cpus_bare),
        **cpu_fields,
        "spread": spread,
        "time_fractions": {k: median(v) for k, v in fractions.items()},
        **tick_budget(period=period, bare=(bare, sim_s), floor=(drv, median(drivers_physics), sim_s),
                      stack=(wall, sim_s), stack_logged=(wall_l, sim_l),
                      stages=({k: median(v) for k, v in stage_s.items()}, sim_t)),
        **{f"{k}_thread": v for k, v in budget_thread.items()},
        "timer_cost": median(walls_t) - 1.0,
        "repetitions": reps,
    }


def run(*, quick: bool = False) -> BenchResult:
    """Full stack vs bare physics for each scenario (see the module docstring)."""
    from hiercon_mj.experiment import apply_overrides, load_experiment
    from hiercon_mj.resources import scenario_path
    from hiercon_mj.runtime.runner import with_run_options

    load0 = _load()
    rows = []
    reps = 1 if quick else 5
    for name, file, overrides in SCENARIOS:
        exp = apply_overrides(load_experiment(scenario_path(file)), dict(overrides))
        exp = with_run_options(exp, driver="mujoco", duration=10.0) if quick else with_run_options(
            exp, driver="mujoco", laps=1)
        rows.append(measure(name, exp, reps=reps))
    first = rows[0]
    return BenchResult(
        name="fullstack",
        median_ms=1e3 / first["rtf"],
        baseline_median_ms=1e3 / first["bare_rtf"],
        rows=rows,
        baseline="bare mujoco.mj_step on the same arena (ms of wall time per simulated second)",
        extra={"unit": "wall ms per simulated second (thesis_ch7)", "load_average": [load0, _load()],
               "clock": "ratios *_thread: CPU time of the loop's thread (time.thread_time); *_cpu: the process's"
                        " CPU time; the others: wall clock"},
    )


def _load() -> list[float] | None:
    """The 1, 5 and 15 min load averages (``None`` where the platform has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def figure(result: BenchResult | dict[str, Any], path: str | Path) -> Path:
    """rtf of the full stack (without / with the log) and of bare physics against the number of robots,
    from a fullstack result (the rows at the 100 Hz estimator: thesis_ch7, team3, team5, team10), with
    the real-time line, the goals (logged rtf ≥ 50 at 3 robots; logged ≤ 1.3 × bare) and, by the wall clock,
    the floor (the driver loop with no layers: ``bare_rtf / floor_overhead``); log-log axes.
    Left: by the wall clock; right (when the rows have them): by the process's CPU time (what a loaded
    machine does not distort). Writes ``path`` (PNG) and returns it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = result.to_json() if isinstance(result, BenchResult) else result
    rows = sorted((r for r in data["rows"] if "/" not in r["scenario"]), key=lambda r: r["robots"])
    n = [r["robots"] for r in rows]
    panels = [("", "wall")] + ([("_cpu", "CPU")] if rows and "rtf_cpu" in rows[0] else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), dpi=150, sharey=True, squeeze=False)
    top = 1.6 * max([50.0] + [r[k + sfx] for r in rows for k in ("bare_rtf", "rtf", "rtf_logged") for sfx, _ in panels])
    for ax, (suffix, clock) in zip(axes[0], panels, strict=True):
        for key, label, style, dy in (("bare_rtf", "bare physics (mj_step, same arena)", "s--", 4),
                                      ("rtf", "full stack, no log", "o-", 4),
                                      ("rtf_logged", "full stack + MCAP log, Foxglove topics, tables", "^-", -10)):
            ys = [r[key + suffix] for r in rows]
            ax.plot(n, ys, style, label=label)
            for x, y in zip(n, ys, strict=True):
                ax.annotate(f"{y:.0f}", (x, y), textcoords="offset points", xytext=(5, dy), fontsize=7)
        if not suffix and all("floor_overhead" in r for r in rows):
            ys = [r["bare_rtf"] / r["floor_overhead"] for r in rows]
            ax.plot(n, ys, "d-.", color="tab:purple", ms=4,
                    label="floor: driver loop alone (observe, constant command, wait_until)")
            for x, y in zip(n, ys, strict=True):
                ax.annotate(f"{y:.0f}", (x, y), textcoords="offset points", xytext=(-14, 4), fontsize=7,
                            color="tab:purple")
        ax.plot(n, [r["bare_rtf" + suffix] / 1.3 for r in rows], ":", color="grey",
                label="goal for the logged stack: bare / 1.3")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.text(n[-1], 1.08, "real time", fontsize=7, ha="right")
        ax.plot([3], [50], marker="*", color="tab:red", ms=10, ls="none", label="goal: logged rtf ≥ 50 at 3 robots")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(n, [str(v) for v in n])
        ax.set_xlabel("robots")
        ax.set_ylabel(f"real-time factor (simulated s / {clock} s)")
        ax.set_title(f"by the {clock} clock", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylim(0.7, top)
        ax.legend(fontsize=6.5, loc="lower left")
    load = data.get("load_average")
    sim_s = rows[0]["sim_s"] if rows else 0.0
    note = f"; load average {load[0][0]:.1f} → {load[1][0]:.1f}" if load and load[0] and load[1] else ""
    fig.suptitle(f"hiercon bench fullstack: MuJoCo, {sim_s:g} s simulated per run{note}", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
