"""The sim-to-real workflow end to end (issue 19): `hiercon calibrate --manoeuvre` on a MuJoCo robot whose knobs
are hidden from the fit (a seeded `worn` variant and a random robot), then the compensation fitted on that run
evaluated on another seed; refusals of what cannot be trusted."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.drivers.compensation import CompensatedDriver, load_wheel_map
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.manoeuvre import manoeuvre_commands, moving_seconds, wheel_map_from_calibration
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.resources import scenario_path
from hiercon_mj.sim import RobotKnobs, preset, save_preset
from hiercon_mj.wheels import WheelSpeeds


def _hidden(kind: str) -> RobotKnobs:
    rng = np.random.default_rng(19)
    if kind == "worn":
        w = preset("worn")
        return w.replace(wheel_gain=(w.wheel_gain[0] * rng.uniform(0.8, 0.9), w.wheel_gain[1] * rng.uniform(1.0, 1.05)))
    return RobotKnobs(wheel_gain=tuple(rng.uniform(0.75, 1.15, 2)), radius_scale=tuple(rng.uniform(0.97, 1.0, 2)),
                      command_latency=0.01 * int(rng.integers(1, 5)), deadband=0.0, motor_noise=0.02,
                      pose_noise=0.001, pose_heading_noise=0.01)


def _drift(driver: object, seed: int) -> float:
    """|heading change| [rad] after 2 s of a straight 0.08 m/s command (true pose)."""
    driver.reset(poses={"elisa1": (0.375, 0.375, 0.0)}, seed=seed)
    th0 = driver.true_pose("elisa1")[2]
    t = 0.0
    while t < 2.0 - 1e-9:
        driver.observe()
        driver.command({"elisa1": WheelSpeeds(0.08, 0.08)})
        t += 0.05
        driver.wait_until(t)
    return abs(math.remainder(driver.true_pose("elisa1")[2] - th0, 2 * math.pi))


@pytest.mark.parametrize("kind", ["worn", "random"])
@pytest.mark.slow
def test_manoeuvre_fit_compensates_a_hidden_robot_on_another_seed(kind: str, tmp_path: Path) -> None:
    hidden = _hidden(kind)
    save_preset(hidden, tmp_path / "hidden.toml")
    text = scenario_path("lab_case1").read_text()
    text = text.replace('name = "elisa1"', f'name = "elisa1"\npreset = "{tmp_path / "hidden.toml"}"')
    (tmp_path / "exp.toml").write_text(text)
    out = tmp_path / "cal"
    proc = subprocess.run([sys.executable, "-m", "hiercon_mj.cli", "calibrate", "--manoeuvre",
                           str(tmp_path / "exp.toml"), "--out", str(out)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    m = load_wheel_map(out / "elisa1" / "compensation.toml", robot="elisa1")
    truth = [g * s for g, s in zip(hidden.wheel_gain, hidden.radius_scale, strict=True)]
    assert m.wheel_gain == pytest.approx(truth, abs=0.02)
    assert m.command_latency == pytest.approx(hidden.command_latency, abs=0.0100001)
    ws = grid_workspace(3, 3, cell_size=0.25)
    raw = MujocoDriver(ws, ["elisa1"], knobs={"elisa1": hidden})
    comp = CompensatedDriver(MujocoDriver(ws, ["elisa1"], knobs={"elisa1": hidden}), {"elisa1": m},
                             speed_max=0.6, wheel_base=0.041)
    d_raw, d_comp = _drift(raw, seed=7), _drift(comp, seed=7)  # another seed than the fit's
    expected_raw = abs(truth[1] - truth[0]) * 0.08 * 2.0 / 0.041  # closed form of the uncompensated drift
    assert d_raw == pytest.approx(expected_raw, rel=0.25)
    assert d_comp < 0.15 * d_raw
    raw.close()
    comp.close()


def test_manoeuvre_is_documented_excitation_and_short_logs_are_refused() -> None:
    t, wheels = manoeuvre_commands()
    assert moving_seconds(t, wheels, float(t[-1]) + 0.05) >= 15.0
    v = wheels.mean(axis=1)
    assert len(np.unique(np.round(v[v > 0.04], 3))) >= 3  # speed steps
    assert np.any(np.abs(wheels[:, 1] - wheels[:, 0]) > 0.1)  # spins in place
    levels = np.unique(np.round(np.abs(wheels[wheels[:, 0] == wheels[:, 1]][:, 0]), 4))
    assert {0.005, 0.01, 0.015, 0.02, 0.025, 0.03} <= set(levels.tolist())  # the deadband probe

    class Res:
        robot = "elisa1"
        wheel_gain = (0.9, 1.0)
        deadband = 0.0
        command_latency = 0.02
        pose_latency = 0.0
        wheel_gain_ci95 = ((0.89, 0.91), (0.99, 1.01))

    with pytest.raises(ConfigError, match="too little excitation"):
        wheel_map_from_calibration(Res(), excitation_s=2.0)
    Res.wheel_gain = (0.4, 1.0)
    with pytest.raises(ConfigError, match=r"implausible fitted left wheel gain 0\.4"):
        wheel_map_from_calibration(Res(), excitation_s=20.0)


@pytest.mark.slow
def test_experiment_names_the_presets_and_a_bad_one_is_refused(tmp_path: Path) -> None:
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.experiments.points import run_point

    exp = load_experiment(scenario_path("lab_case1"))
    (tmp_path / "c.toml").write_text('robot = "elisa2"\nwheel_gain = [0.9, 1.0]\nexcitation_s = 10.0\n')
    row = run_point({"key": "k", "params": {}, "seed": 0, "base": exp.to_dict(), "run_dir": str(tmp_path / "p"),
                     "driver": "mujoco", "fixed": {"sim.compensation": [str(tmp_path / "c.toml")],
                                                   "run.duration": 1.0}})
    assert row["status"] == "error"
    assert "robot 'elisa2', which is not in this experiment" in row["error"]


@pytest.mark.slow
def test_calibrate_cli_needs_a_log_or_a_manoeuvre(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hiercon_mj.cli import main

    assert main(["calibrate"]) == 2  # bad usage
    assert "give a recorded run (LOG) or --manoeuvre FILE" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path), "--manoeuvre", str(scenario_path("lab_case1"))]) == 2
    assert "not both" in capsys.readouterr().err
