"""``hiercon bench fullstack`` on a tiny configuration: its structure and invariants, not its timings.

* The driving baseline: a run's own ``mj_step`` calls, recorded (:func:`record_physics`) and replayed open loop
  into bare MuJoCo (:func:`replay`), reproduce the run's ``qpos`` after every call bit for bit (same model,
  same start, same commands → same physics), and the commands do drive the robots (they move).
* A row (:func:`measure`) has every wall, process-CPU and loop-thread-CPU field; the thread-CPU ratios obey
  what holds whatever the load: the full stack does the driving physics and more on its thread (overhead
  against the driving baseline > 1), the driver loop does its replayed physics and more (its Python > 0),
  spreads bracket the medians, the CPU stages add up to the timed run's thread time.
"""

from __future__ import annotations

import numpy as np
import pytest

from hiercon_mj.bench.fullstack import measure, record_physics, replay
from hiercon_mj.experiment import load_experiment
from hiercon_mj.resources import scenario_path
from hiercon_mj.runtime.runner import run_experiment, with_run_options
from hiercon_mj.runtime.setup import build_components
from hiercon_mj.runtime.timing import STAGES


def _exp(name: str, duration: float):
    return with_run_options(load_experiment(scenario_path(name)), driver="mujoco", duration=duration)


@pytest.mark.parametrize("scenario", ["thesis_ch7", "team3"])
def test_replayed_commands_reproduce_the_runs_qpos(scenario):
    exp = _exp(scenario, 2.0)
    comps = build_components(exp)
    with record_physics() as recorded:
        res = run_experiment(exp, out_dir=None, components=comps, figures=False, status=lambda line: None)
    rec = recorded[0]
    assert rec.steps * rec.model.opt.timestep == pytest.approx(res.outcome.t_end, abs=rec.model.opt.timestep)
    assert len(rec.ctrl) == len(rec.nstep) == len(rec.qpos) > 10
    assert np.ptp(rec.ctrl, axis=0).max() > 0.1  # the commands change: the robots are driven [rad/s]
    free = rec.model.jnt_qposadr[rec.model.jnt_type == 0]  # each robot's free joint: x, y at qpos[a], qpos[a + 1]
    moved = np.hypot(rec.qpos[-1, free] - rec.start.qpos[free], rec.qpos[-1, free + 1] - rec.start.qpos[free + 1])
    assert moved.max() > 0.02  # [m]
    _, _, qpos = replay(rec, keep_qpos=True)
    assert qpos is not None and np.array_equal(qpos, rec.qpos)  # bit for bit, after every call
    # and the same commands with one perturbed → different physics (the comparison can fail)
    rec.ctrl[len(rec.ctrl) // 2] += 1.0
    _, _, other = replay(rec, keep_qpos=True)
    assert not np.array_equal(other, rec.qpos)


def test_a_row_has_every_field_and_its_cpu_invariants():
    row = measure("thesis_ch7", _exp("thesis_ch7", 1.0), reps=2)
    assert row["repetitions"] == 2 and row["sim_s"] == pytest.approx(1.0)
    wall = ("rtf", "overhead", "rtf_logged", "overhead_logged", "rtf_logged_base", "overhead_logged_base",
            "bare_rtf", "bare_driving_rtf", "overhead_logged_driving", "driver_overhead", "layers_overhead")
    process = ("rtf_cpu", "rtf_logged_cpu", "bare_rtf_cpu", "overhead_cpu", "overhead_logged_cpu")
    thread = ("rtf_thread", "rtf_logged_thread", "rtf_logged_base_thread", "bare_rtf_thread",
              "bare_driving_rtf_thread", "overhead_thread", "overhead_logged_thread", "overhead_logged_base_thread",
              "overhead_driving_thread", "overhead_logged_driving_thread", "driving_physics_overhead_thread",
              "driver_overhead_thread", "layers_overhead_thread")
    for k in wall + process + thread:
        assert row[k] > 0, k
    for k, (lo, hi) in row["spread"].items():
        assert lo <= row[k] <= hi, k
    assert set(row["spread"]) >= set(thread)
    # the stack's thread does the driving physics and more; so do the logged stack and the driver loop
    assert row["overhead_driving_thread"] > 1.0 and row["overhead_logged_driving_thread"] > 1.0
    assert row["overhead_thread"] == pytest.approx(row["overhead_driving_thread"]
                                                   * row["driving_physics_overhead_thread"], rel=0.5)
    us = row["tick_us_thread"]
    assert set(us) == {"bare", "bare_driving", "floor", "floor_physics", "floor_python", "stack", "stack_logged"}
    assert us["floor_python"] > 0 and us["floor"] > us["floor_physics"] > 0
    assert us["stack"] > us["bare_driving"] and us["stack_logged"] > us["bare_driving"]
    stages = row["stage_us_thread"]
    assert list(stages) == list(STAGES) and all(v >= 0 for v in stages.values())
    assert stages["physics"] > 0 and stages["log"] > 0
    assert row["floor_overhead_thread"] > 1.0 and row["floor_layers_overhead_thread"] > 1.0
    assert row["log_writer_us"] >= 0
    # the old keys are all still there (the --json output keeps them)
    for k in ("tick_us", "stage_us", "floor_overhead", "floor_physics_overhead", "run_physics_overhead",
              "floor_layers_overhead", "time_fractions", "timer_cost", "foxglove_tables_cost", "verdict"):
        assert k in row, k


def test_bad_settings_are_named():
    from hiercon_mj.runtime.timing import LoopTimer

    with pytest.raises(ValueError, match="`clock` must be 'wall' or 'thread', got 'cpu'"):
        LoopTimer(clock="cpu")
    with pytest.raises(ValueError, match="needs the loop's thread CPU time"):
        LoopTimer(clock="thread").finish(1.0)
    with pytest.raises(ValueError, match="`reps` must be >= 1, got 0"):
        measure("thesis_ch7", _exp("thesis_ch7", 1.0), reps=0)


def test_thread_stages_take_the_timers_cost_back_out_per_call():
    from hiercon_mj.bench.fullstack import thread_stages, timer_call_cost

    seconds = dict.fromkeys(STAGES, 0.0)
    seconds.update(physics=1.0, driver=0.5, sense=0.3, log=0.6, other=0.1)
    calls = dict.fromkeys(STAGES, 0)
    calls.update(driver=300, sense=100, log=600)
    out = thread_stages(seconds, calls, per_call=5e-4, untimed=2.5)  # 0.5 ms per timed call
    assert list(out) == list(STAGES)
    assert out["physics"] == pytest.approx(1.0)  # not a timed call: untouched
    assert out["driver"] == pytest.approx(0.5 - 0.15) and out["sense"] == pytest.approx(0.3 - 0.05)
    assert out["log"] == pytest.approx(0.6 - 0.3)
    assert out["other"] == pytest.approx(2.5 - (1.0 + 0.35 + 0.25 + 0.3))  # the rest of the untimed run
    assert sum(out.values()) == pytest.approx(2.5)
    assert thread_stages(seconds, calls, per_call=1.0, untimed=2.5)["log"] == 0.0  # never below 0
    # a timed call costs at least the two thread-clock reads it makes (not a timing: a lower bound of 0
    # and an upper bound far above any clock read, 1 ms)
    assert 0.0 < timer_call_cost(calls=2000) < 1e-3
