"""``hiercon bench physics``: real-time factor of the MuJoCo driver vs bare ``mj_step`` on the same model.

For 1, 3 and 10 robots: ours = the run-time loop's use of :class:`~hiercon_mj.drivers.mujoco.MujocoDriver`
(every observation period ``observe()``, ``command()`` to every robot, ``wait_until(t + period)``), with
the "lab" preset so latency, noise and dropouts are all being processed; baseline = one
``mujoco.mj_step(model, data, nstep)`` call over the same simulated time on the same compiled model with
constant controls (pure physics, no Python per step), in the same process. Rows: ``robots``, ``rtf``
(simulated s per wall s, ours), ``bare_rtf``, ``overhead`` (our wall time / bare wall time),
``steps_per_s`` (ours), ``bare_rtf_islands`` (bare physics with MuJoCo's constraint islands on, the
setting before models/elisa3.xml turned them off, same process) and ``profile``: where bare ``mj_step``
spends its time, as fractions of the step from MuJoCo's own timers (``data.timer``; the median over
chunks of 100 steps, so that a chunk preempted on a loaded machine does not count).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from hiercon_mj.bench import BenchResult, median
from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sim.knobs import preset

ROBOTS: tuple[int, ...] = (1, 3, 10)

#: Stages of ``mj_step`` reported by :func:`profile` (MuJoCo timer names, lower case, without ``mjTIMER_``).
STAGES: tuple[str, ...] = ("pos_kinematics", "pos_inertia", "pos_collision", "pos_make", "pos_project",
                           "velocity", "actuation", "constraint", "advance")
_ISLAND = int(mujoco.mjtDisableBit.mjDSBL_ISLAND)


def _ours(drv: MujocoDriver, duration: float) -> float:
    """Wall seconds for ``duration`` simulated seconds of the run-time loop."""
    names = drv.robot_names
    drv.reset(poses={n: (0.2 + 0.25 * (i % 5), 0.2 + 0.25 * (i // 5), 0.0) for i, n in enumerate(names)}, seed=0)
    period = drv.observation_period
    steps = round(duration / period)
    t0 = time.perf_counter()
    for k in range(steps):
        obs = drv.observe()
        s = 0.05 + 0.05 * np.sin(k * period)
        drv.command({n: WheelSpeeds(s, 0.1 - s) for n in obs.robots})
        drv.wait_until((k + 1) * period)
    return time.perf_counter() - t0


def _bare(drv: MujocoDriver, duration: float) -> float:
    """Wall seconds of bare ``mj_step`` for ``duration`` simulated seconds on the driver's model."""
    m = drv.model
    d = mujoco.MjData(m)
    mujoco.mj_copyData(d, m, drv.data)
    d.ctrl[:] = 10.0
    nstep = round(duration / m.opt.timestep)
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=nstep)
    return time.perf_counter() - t0


def profile(model: mujoco.MjModel, data: mujoco.MjData, *, chunks: int = 20, chunk: int = 100) -> dict[str, float]:
    """Fractions of bare ``mj_step`` per stage (:data:`STAGES`, plus ``step_us``: µs per step, wall).

    Each stage's time per step is the median over ``chunks`` runs of ``chunk`` steps (from a copy of
    ``data``, constant controls); fractions are of the median whole step.
    """
    d = mujoco.MjData(model)
    mujoco.mj_copyData(d, model, data)
    d.ctrl[:] = 10.0
    per: dict[str, list[float]] = {k: [] for k in (*STAGES, "step")}
    timers = {k: int(getattr(mujoco.mjtTimer, "mjTIMER_" + k.upper())) for k in per}
    for _ in range(chunks):
        for i in range(int(mujoco.mjtTimer.mjNTIMER)):
            d.timer[i].duration = 0.0
            d.timer[i].number = 0
        mujoco.mj_step(model, d, nstep=chunk)
        for k, i in timers.items():
            per[k].append(d.timer[i].duration / chunk)
    step = median(per["step"])
    out = {k: median(per[k]) / step for k in STAGES}
    out["step_us"] = step * 1e6
    return out


def run(*, quick: bool = False) -> BenchResult:
    """Run the benchmark; ``quick`` simulates 0.2 s once per size instead of 2 s five times."""
    duration, repeat = (0.2, 1) if quick else (2.0, 5)
    ws = grid_workspace(4, 5)
    rows = []
    ours_ms_1 = bare_ms_1 = 0.0
    for n in ROBOTS:
        names = [f"elisa{i + 1}" for i in range(n)]
        drv = MujocoDriver(ws, names, knobs={name: preset("lab") for name in names})
        _ours(drv, min(duration, 0.05))  # warm-ups
        _bare(drv, min(duration, 0.05))
        ours, bare, islands = [], [], []
        m = drv.model
        for _ in range(repeat):  # interleaved, so load changes on a shared machine hit all alike
            ours.append(_ours(drv, duration))
            bare.append(_bare(drv, duration))
            flags = m.opt.disableflags
            m.opt.disableflags = flags & ~_ISLAND
            islands.append(_bare(drv, duration))
            m.opt.disableflags = flags
        prof = profile(m, drv.data, chunks=3 if quick else 20)
        drv.close()
        o, b = median(ours), median(bare)
        rows.append({
            "robots": n,
            "rtf": duration / o,
            "bare_rtf": duration / b,
            "overhead": o / b,
            "steps_per_s": duration / drv.timestep / o,
            "bare_rtf_islands": duration / median(islands),
            "profile": prof,
        })
        if n == 1:
            ours_ms_1, bare_ms_1 = o / duration * 1e3, b / duration * 1e3
    return BenchResult(
        name="physics",
        median_ms=ours_ms_1,
        baseline_median_ms=bare_ms_1,
        rows=rows,
        baseline="bare mj_step(nstep) on the same model",
        extra={"unit": "wall ms per simulated second, 1 robot", "simulated_s": duration, "repeat": repeat},
    )
