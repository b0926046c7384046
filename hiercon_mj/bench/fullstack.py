"""``hiercon bench fullstack``: real-time factor of the whole hierarchy on MuJoCo vs bare physics.

For ``thesis_ch7`` (one robot) and ``team3`` (three robots): ours = the full stack — planner events,
MPC every T, interpolator + tracker every tracker period, estimator, contract signal recording, MuJoCo
driver — over one lap (``quick``: 10 s of simulated time); baseline = bare ``mujoco.mj_step(model, data,
nstep)`` on the same compiled arena (same robots, same timestep) over the same simulated time, constant
controls, in the same process. The layers are built (sets, planner, MPC matrices) before the clock starts.

Rows: ``scenario``, ``robots``, ``sim_s``, ``rtf`` (simulated s per wall s, full stack without a log),
``overhead`` (full stack wall / bare physics wall), ``rtf_logged`` / ``overhead_logged`` (the same with the
MCAP log written, as ``hiercon run`` does), ``bare_rtf``. Goal: ``rtf >= 50`` for one robot and
``overhead <= 2``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import mujoco

from hiercon_mj.bench import BenchResult
from hiercon_mj.experiments.config import Experiment
from hiercon_mj.runtime.setup import Components

SCENARIOS: tuple[str, ...] = ("thesis_ch7", "team3")


def _bare(exp: Experiment, components: Components, sim_s: float) -> float:
    """Wall seconds of bare mj_step over ``sim_s`` on the scenario's arena."""
    from hiercon_mj.runtime.setup import make_driver, start_poses

    drv = make_driver(exp, components.workspace, "mujoco")
    try:
        drv.reset(poses=start_poses(exp), seed=0)
        m, d = drv.model, drv.data
        d.ctrl[:] = 0.5 * (m.actuator_ctrlrange[:, 0] + m.actuator_ctrlrange[:, 1]) if m.nu else 0.0
        nstep = max(1, round(sim_s / m.opt.timestep))
        chunk = 1000
        t0 = time.perf_counter()
        done = 0
        while done < nstep:
            k = min(chunk, nstep - done)
            mujoco.mj_step(m, d, nstep=k)
            done += k
        return time.perf_counter() - t0
    finally:
        drv.close()


def _full(exp: Experiment, components: Components, *, log: bool) -> tuple[float, float, str]:
    """(simulated s, wall s of the loop, verdict) of one full-stack run."""
    from hiercon_mj.runtime.runner import run_experiment

    if log:
        with tempfile.TemporaryDirectory() as tmp:
            res = run_experiment(exp, out_dir=Path(tmp) / "run", components=components, figures=False,
                                 status=lambda line: None)
    else:
        res = run_experiment(exp, out_dir=None, components=components, figures=False, status=lambda line: None)
    return res.outcome.t_end, res.outcome.wall_s, res.outcome.verdict


def run(*, quick: bool = False) -> BenchResult:
    """Full stack vs bare physics for each scenario (see the module docstring)."""
    from hiercon_mj.commands.demo import scenario_path
    from hiercon_mj.experiments.config import load_experiment
    from hiercon_mj.runtime.runner import with_run_options
    from hiercon_mj.runtime.setup import build_components

    rows = []
    ours_ms, base_ms = [], []
    for name in SCENARIOS:
        exp = load_experiment(scenario_path(name))
        exp = with_run_options(exp, driver="mujoco", duration=10.0) if quick else with_run_options(
            exp, driver="mujoco", laps=1)
        comps = build_components(exp)
        sim_s, wall, verdict = _full(exp, comps, log=False)
        sim_l, wall_l, _ = _full(exp, comps, log=True)
        bare = _bare(exp, comps, sim_s)
        rows.append({
            "scenario": name,
            "robots": len(exp.robots),
            "sim_s": sim_s,
            "verdict": verdict,
            "rtf": sim_s / wall,
            "overhead": wall / bare,
            "rtf_logged": sim_l / wall_l,
            "overhead_logged": (wall_l / sim_l) / (bare / sim_s),
            "bare_rtf": sim_s / bare,
        })
        ours_ms.append(1e3 * wall / sim_s)
        base_ms.append(1e3 * bare / sim_s)
    return BenchResult(
        name="fullstack",
        median_ms=ours_ms[0],
        baseline_median_ms=base_ms[0],
        rows=rows,
        baseline="bare mujoco.mj_step on the same arena (ms of wall time per simulated second)",
        extra={"unit": "wall ms per simulated second (thesis_ch7)"},
    )
