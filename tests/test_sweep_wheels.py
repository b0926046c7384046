"""Wheel step sweeps with mujoco.rollout: the same states as a Python mj_step loop and as the driver."""

from __future__ import annotations

import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.experiments.wheels import StepPoint, WheelStepSweep, default_points


@pytest.fixture(scope="module")
def sweep() -> WheelStepSweep:
    s = WheelStepSweep()
    yield s
    s.close()


def test_rollout_equals_python_loop(sweep: WheelStepSweep) -> None:
    pts = [*default_points(12), StepPoint(kv=4.5e-05), StepPoint(deadband=0.2)]
    a = sweep.rollout(pts, duration=0.08, nthread=2)
    b = sweep.loop(pts, duration=0.08)
    np.testing.assert_array_equal(a.speeds, b.speeds)
    assert a.speeds.shape == (14, 80, 2)
    assert np.all(a.speeds[-1] == 0.0)  # a deadband above the set-point: no motion


def test_step_response_matches_the_knobs(sweep: WheelStepSweep) -> None:
    pts = [StepPoint(), StepPoint(wheel_gain=(0.8, 1.0)), StepPoint(command_latency=0.03),
           StepPoint(kv=4.5e-5), StepPoint(kv=1.8e-4)]
    r = sweep.rollout(pts, setpoint=(0.1, 0.1), duration=0.25)
    m = r.metrics()
    # steady state: the P servo's error is < 0.5 % (the model's doc); the gain scales the wheel
    assert m[0]["left_ratio"] == pytest.approx(1.0, abs=0.005)
    assert m[1]["left_ratio"] == pytest.approx(0.8, abs=0.005)
    assert m[1]["right_ratio"] == pytest.approx(1.0, abs=0.005)
    # latency shifts the onset by exactly the latency
    assert m[2]["left_onset_s"] - m[0]["left_onset_s"] == pytest.approx(0.03, abs=1e-9)
    # a stiffer servo rises faster
    assert m[4]["left_rise_s"] < m[0]["left_rise_s"] < m[3]["left_rise_s"]


def test_rollout_agrees_with_the_driver(sweep: WheelStepSweep) -> None:
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.sim import RobotKnobs

    knobs = RobotKnobs(wheel_gain=(0.9, 1.05), command_latency=0.02, deadband=0.01)
    r = sweep.rollout([StepPoint(wheel_gain=knobs.wheel_gain, command_latency=0.02, deadband=0.01)],
                      setpoint=(0.12, 0.08), duration=0.1)
    drv = MujocoDriver(grid_workspace(1, 1), ["elisa1"], knobs={"elisa1": knobs})
    drv.reset(poses={"elisa1": (0.125, 0.125, 0.0)}, seed=0)
    drv.command({"elisa1": WheelSpeeds(0.12, 0.08)})
    got = []
    for k in range(1, 101):
        drv.wait_until(k * 0.001)
        got.append(drv.true_wheel_speeds("elisa1"))
    drv.close()
    np.testing.assert_allclose(np.array(got), r.speeds[0], atol=1e-12)


def test_bad_inputs(sweep: WheelStepSweep) -> None:
    with pytest.raises(ValueError, match="duration"):
        sweep.rollout([StepPoint()], duration=0.0)
    with pytest.raises(ValueError, match="whole number of physics steps"):
        sweep.rollout([StepPoint(command_latency=0.0005)])
    with pytest.raises(ValueError, match="kv"):
        sweep.rollout([StepPoint(kv=-1.0)])
    with pytest.raises(ValueError, match="nthread"):
        sweep.rollout([StepPoint()], nthread=0)


@pytest.mark.slow
def test_wheel_step_sweep_kind(tmp_path, sweep: WheelStepSweep) -> None:
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiments.sweep import run_sweep, sweep_from_mapping

    d = sweep_from_mapping({"name": "w", "kind": "wheel_step", "objective": "step.left_rise_s",
                            "step": {"left": 0.1, "right": 0.05, "duration": 0.3},
                            "parameters": [{"key": "knobs.asymmetry", "values": [0.0, 0.1]},
                                           {"key": "servo.kv", "values": [4.5e-5, 9e-5]}]})
    res = run_sweep(d, tmp_path, progress=False)
    assert len(res.rows) == 4 and all(r["status"] == "ok" for r in res.rows)
    pts = [StepPoint(wheel_gain=(1.0 - a, 1.0), kv=kv) for a in (0.0, 0.1) for kv in (4.5e-5, 9e-5)]
    ref = sweep.rollout(pts, setpoint=(0.1, 0.05), duration=0.3).metrics()
    for row, m in zip(res.rows, ref, strict=True):
        assert row["step.left_ratio"] == m["left_ratio"] and row["step.right_rise_s"] == m["right_rise_s"]
    # steady turn rate of the wheel mismatch (settled after 0.3 s): (v_r - v_l) / L, v_l scaled by (1 - a)
    L = sweep.driver.wheel_base
    assert res.rows[2]["step.heading_rate"] == pytest.approx((0.05 - 0.09) / L, rel=0.01)
    assert res.rows[0]["step.heading_rate"] == pytest.approx((0.05 - 0.1) / L, rel=0.01)
    assert run_sweep(d, tmp_path, progress=False).ran == []
    with pytest.raises(ConfigError, match=r"tracking\.kp"):
        sweep_from_mapping({"name": "w", "kind": "wheel_step",
                            "parameters": [{"key": "tracking.kp", "values": [1.0]}]})
