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
``repetitions`` (medians over interleaved repetitions: 3; ``quick``: 1). The floor (:func:`tick_budget`):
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

Where the time goes: ``time_fractions`` {physics, driver, sense, top, middle, bottom, monitors, log, other}
are the shares of the loop's wall time of one more logged run per repetition, timed by a
:class:`~hiercon_mj.runtime.timing.LoopTimer` (stages in :mod:`hiercon_mj.runtime.timing`; medians per
stage, so they need not add up to exactly 1); ``timer_cost`` is that run's wall over the untimed logged
one, minus 1 (what the timers themselves cost). The bench also reports the machine's load average before
and after (``load_average``). ``hiercon bench fullstack --figure PATH`` draws rtf (full stack, logged,
bare physics) against the number of robots (:func:`figure`).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import mujoco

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


def _bare(exp: Experiment, components: Components, sim_s: float) -> tuple[float, float]:
    """(wall s, CPU s) of bare mj_step over ``sim_s`` on the scenario's arena."""
    from hiercon_mj.runtime.setup import make_driver, start_poses

    drv = make_driver(exp, components.workspace, "mujoco")
    try:
        drv.reset(poses=start_poses(exp), seed=0)
        m, d = drv.model, drv.data
        d.ctrl[:] = 0.5 * (m.actuator_ctrlrange[:, 0] + m.actuator_ctrlrange[:, 1]) if m.nu else 0.0
        nstep = max(1, round(sim_s / m.opt.timestep))
        chunk = 1000
        t0, c0 = time.perf_counter(), time.process_time()
        done = 0
        while done < nstep:
            k = min(chunk, nstep - done)
            mujoco.mj_step(m, d, nstep=k)
            done += k
        return time.perf_counter() - t0, time.process_time() - c0
    finally:
        drv.close()


def _driver_only(exp: Experiment, components: Components, sim_s: float, period: float) -> tuple[float, float]:
    """(wall s, s in ``mj_step``) of the driver alone over ``sim_s``: observe / command / wait_until every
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
        t0 = time.perf_counter()
        for k in range(steps):
            drv.observe()
            drv.command(cmd)
            drv.wait_until((k + 1) * period)
        wall = time.perf_counter() - t0
        return wall, float(step_timer.duration) - p0
    finally:
        drv.close()


def _full(exp: Experiment, components: Components, *, log: bool, extras: bool = True,
          timer: Any = None) -> tuple[float, float, str, float]:
    """(simulated s, wall s of the loop, verdict, CPU s of the loop) of one full-stack run; ``extras = False``
    logs without the Foxglove topics (``run.foxglove``) and the sample tables (``run.tables``); ``timer``: a
    :class:`~hiercon_mj.runtime.timing.LoopTimer` splitting the loop's time into stages."""
    import dataclasses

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
    return res.outcome.t_end, res.outcome.wall_s, res.outcome.verdict, res.outcome.cpu_s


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


def run(*, quick: bool = False) -> BenchResult:
    """Full stack vs bare physics for each scenario (see the module docstring)."""
    from hiercon_mj.experiment import apply_overrides, load_experiment
    from hiercon_mj.resources import scenario_path
    from hiercon_mj.runtime.runner import with_run_options
    from hiercon_mj.runtime.setup import build_components
    from hiercon_mj.runtime.timing import STAGES, LoopTimer

    load0 = _load()
    rows = []
    ours_ms, base_ms = [], []
    reps = 1 if quick else 3
    for name, file, overrides in SCENARIOS:
        exp = apply_overrides(load_experiment(scenario_path(file)), dict(overrides))
        exp = with_run_options(exp, driver="mujoco", duration=10.0) if quick else with_run_options(
            exp, driver="mujoco", laps=1)
        comps = build_components(exp)
        walls, walls_l, walls_b, bares, drivers, drivers_physics, walls_t = [], [], [], [], [], [], []
        stage_s: dict[str, list[float]] = {k: [] for k in STAGES}
        cpus, cpus_l, cpus_bare = [], [], []
        fractions: dict[str, list[float]] = {k: [] for k in STAGES}
        period = float(exp.run.estimator_period or exp.sim.observation_period)
        _full(exp, comps, log=True)  # warm-up, untimed: what the layers build lazily on their first run
        for _ in range(reps):  # interleaved, so a load change on the machine hits all of them alike
            sim_s, wall, verdict, cpu = _full(exp, comps, log=False)
            sim_l, wall_l, _, cpu_l = _full(exp, comps, log=True)
            sim_b, wall_b, _, _ = _full(exp, comps, log=True, extras=False)
            cpus.append(cpu / sim_s)
            cpus_l.append(cpu_l / sim_l)
            walls.append(wall)
            walls_l.append(wall_l)
            walls_b.append(wall_b)
            bare_wall, bare_cpu = _bare(exp, comps, sim_s)
            bares.append(bare_wall)
            cpus_bare.append(bare_cpu / sim_s)
            drv_wall, drv_physics = _driver_only(exp, comps, sim_s, period)
            drivers.append(drv_wall)
            drivers_physics.append(drv_physics)
            timer = LoopTimer()
            sim_t, wall_t, _, _ = _full(exp, comps, log=True, timer=timer)
            walls_t.append((wall_t / sim_t) / (wall_l / sim_l))
            for k, v in timer.fractions().items():
                fractions[k].append(v)
            for k in STAGES:
                stage_s[k].append(timer.seconds[k])
        wall, wall_l, wall_b = median(walls), median(walls_l), median(walls_b)
        bare, drv = median(bares), median(drivers)
        rows.append({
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
            "driver_overhead": drv / bare,
            "layers_overhead": wall / drv,
            "rtf_cpu": 1.0 / median(cpus),
            "rtf_logged_cpu": 1.0 / median(cpus_l),
            "bare_rtf_cpu": 1.0 / median(cpus_bare),
            "overhead_cpu": median(cpus) / median(cpus_bare),
            "overhead_logged_cpu": median(cpus_l) / median(cpus_bare),
            "time_fractions": {k: median(v) for k, v in fractions.items()},
            **tick_budget(period=period, bare=(bare, sim_s), floor=(drv, median(drivers_physics), sim_s),
                          stack=(wall, sim_s), stack_logged=(wall_l, sim_l),
                          stages=({k: median(v) for k, v in stage_s.items()}, sim_t)),
            "timer_cost": median(walls_t) - 1.0,
            "repetitions": reps,
        })
        ours_ms.append(1e3 * wall / sim_s)
        base_ms.append(1e3 * bare / sim_s)
    return BenchResult(
        name="fullstack",
        median_ms=ours_ms[0],
        baseline_median_ms=base_ms[0],
        rows=rows,
        baseline="bare mujoco.mj_step on the same arena (ms of wall time per simulated second)",
        extra={"unit": "wall ms per simulated second (thesis_ch7)", "load_average": [load0, _load()]},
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
