"""Refusals of compensation presets and options (hiercon_mj/drivers/compensation.py, issue 27 item 4): each
error names the key and the value; a refused fit leaves no calibration files behind
(hiercon_mj/experiments/manoeuvre.py ``calibrate_by_manoeuvre``, hiercon_mj/experiments/calibrate.py
``write_calibration``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiercon_mj.drivers.compensation import (
    DEADBAND_LIMIT,
    WheelMap,
    load_wheel_map,
    save_wheel_map,
    wrap_with_compensation,
)
from hiercon_mj.drivers.ideal import IdealDriver
from hiercon_mj.errors import ConfigError

GOOD = 'robot = "r"\nwheel_gain = [0.9, 1.0]\nexcitation_s = 12.0\n'


@pytest.mark.parametrize(("text", "reason"), [
    ('robot = "r"\nwheel_gain = [0.9, 1.0, 1.1]\nexcitation_s = 12.0\n',
     r"`wheel_gain` must be two numbers \(left, right\), got \[0\.9, 1\.0, 1\.1\]"),
    ('robot = "r"\nwheel_gain = [0.9]\nexcitation_s = 12.0\n', r"`wheel_gain` must be two numbers.*\[0\.9\]"),
    (GOOD + "wheel_gain_ci95 = [[0.91, 0.93], [0.99, 1.01]]\n",
     r"`wheel_gain_ci95` left \[0\.91, 0\.93\] does not hold the left `wheel_gain` 0\.9"),
    (GOOD + "wheel_gain_ci95 = [[0.89, 0.91], [1.01, 1.02]]\n",
     r"`wheel_gain_ci95` right \[1\.01, 1\.02\] does not hold the right `wheel_gain` 1"),
    (GOOD + "wheel_gain_ci95 = [[0.89, 0.91, 0.95], [0.99, 1.01]]\n", r"`wheel_gain_ci95` must be two \(low, high\)"),
    ('robot = "r"\nwheel_gain = [0.9, 1.0]\nexcitation_s = inf\n', r"`excitation_s` must be the finite.*got inf"),
    ('robot = "r"\nwheel_gain = [0.9, 1.0]\nexcitation_s = nan\n', r"`excitation_s` must be the finite.*got nan"),
    (GOOD + "deadband = 0.5\n", r"implausible `deadband` = 0\.5 m/s \(left wheel; must be < 0\.1 m/s"),
    (GOOD + "deadband = [0.02, 0.5]\n", r"implausible `deadband` = 0\.5 m/s \(right wheel; must be < 0\.1 m/s"),
    (GOOD + "deadband = [0.02, 0.01, 0.0]\n", r"`deadband` must be one number or two \(left, right\)"),
    (GOOD + "deadband = 0.1\n", r"implausible `deadband` = 0\.1 m/s"),
])
def test_a_malformed_preset_file_is_refused_naming_the_key_and_value(text: str, reason: str,
                                                                     tmp_path: Path) -> None:
    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(ConfigError, match=reason):
        load_wheel_map(tmp_path / "c.toml")


def test_the_deadband_bound_is_the_stated_physical_limit() -> None:
    """A sixth of the Elisa-3's 0.6 m/s top speed (shared/reference/elisa3.md, 'max speed | 60 cm/s');
    just below it is accepted (a worn robot's 15 or 20 mm/s is far inside)."""
    assert abs(DEADBAND_LIMIT - 0.6 / 6) < 1e-12
    assert WheelMap("r", (1.0, 1.0), deadband=0.099, excitation_s=10.0).deadband == (0.099, 0.099)
    assert WheelMap("r", (1.0, 1.0), deadband=(0.005, 0.02), excitation_s=10.0).deadband == (0.005, 0.02)


def test_a_good_preset_round_trips(tmp_path: Path) -> None:
    (tmp_path / "c.toml").write_text(GOOD + "wheel_gain_ci95 = [[0.89, 0.91], [0.99, 1.01]]\n")
    m = load_wheel_map(tmp_path / "c.toml")
    assert load_wheel_map(save_wheel_map(m, tmp_path / "d.toml")) == m


def test_predict_or_a_wheel_loop_without_presets_is_refused() -> None:
    inner = IdealDriver(["r"])
    with pytest.raises(ConfigError, match=r"`compensation_predict` = true needs compensation presets"):
        wrap_with_compensation(inner, [], wheel_loop="off", speed_max=0.6, wheel_base=0.041, predict=True)
    with pytest.raises(ConfigError, match=r"`wheel_loop` = 'pi' needs compensation presets"):
        wrap_with_compensation(inner, [], wheel_loop="pi", speed_max=0.6, wheel_base=0.041)
    assert wrap_with_compensation(inner, [], wheel_loop="off", speed_max=0.6, wheel_base=0.041) is inner


def test_predict_without_presets_is_refused_through_the_experiment() -> None:
    """The registry's MuJoCo path (``[sim] compensation_predict = true``, no ``compensation``)."""
    from hiercon_mj.experiment import apply_overrides, load_experiment
    from hiercon_mj.planning.workspace import workspace_from_config
    from hiercon_mj.resources import scenario_path
    from hiercon_mj.runtime.setup import make_driver

    exp = apply_overrides(load_experiment(scenario_path("thesis_ch7")), {"sim.compensation_predict": True})
    with pytest.raises(ConfigError, match="`compensation_predict` = true needs compensation presets"):
        make_driver(exp, workspace_from_config(exp.workspace), "mujoco")


def test_a_preset_without_an_address_is_refused_for_a_lab_robot(tmp_path: Path) -> None:
    inner = IdealDriver(["r"])
    bare = save_wheel_map(WheelMap("r", (0.9, 1.0), excitation_s=12.0), tmp_path / "bare.toml")
    with pytest.raises(ConfigError, match=r"bare\.toml: .*robot 'r' has no `address`, refused for the lab robot "
                                          r"at address 1234"):
        wrap_with_compensation(inner, [str(bare)], wheel_loop="off", speed_max=0.6, wheel_base=0.041,
                               addresses={"r": 1234})
    # in simulation (no addresses) it applies; in the lab the robot's own address applies
    assert wrap_with_compensation(inner, [str(bare)], wheel_loop="off", speed_max=0.6, wheel_base=0.041) is not inner
    own = save_wheel_map(WheelMap("r", (0.9, 1.0), excitation_s=12.0, address=1234), tmp_path / "own.toml")
    wrap_with_compensation(inner, [str(own)], wheel_loop="off", speed_max=0.6, wheel_base=0.041,
                           addresses={"r": 1234})


def test_a_refused_manoeuvre_fit_writes_nothing(tmp_path: Path) -> None:
    """A robot whose left wheel turns at 0.42 of its set-point: the fit finds it (the manoeuvre's gains are
    identifiable), the wheel map refuses it (outside GAIN_RANGE), and no calibration file is written."""
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.experiments.manoeuvre import calibrate_by_manoeuvre
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.sim import RobotKnobs

    ws = grid_workspace(3, 3, cell_size=0.25)
    drv = MujocoDriver(ws, ["r"], knobs={"r": RobotKnobs(wheel_gain=(0.42, 1.0))})
    out = tmp_path / "cal"
    try:
        with pytest.raises(ConfigError, match=r"implausible fitted left wheel gain 0\.4"):
            calibrate_by_manoeuvre(drv, "r", ws, (0.375, 0.375, 0.0), out, seed=3)
    finally:
        drv.close()
    for name in ("preset.toml", "report.md", "calibration.json", "calibration.parquet", "compensation.toml"):
        assert not (out / name).exists(), name


def test_a_write_that_fails_part_way_leaves_no_calibration(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hiercon_mj.experiments.calibrate as cal

    res = _result()

    def broken(*_a: object, **_k: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(cal, "_profiles_figure", broken)
    with pytest.raises(OSError, match="disk full"):
        cal.write_calibration(res, tmp_path)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]


def _result() -> object:
    """A complete CalibrationResult of the nominal robot (no replay needed to write one)."""
    from hiercon_mj.experiments.calibrate import CalibrationResult
    from hiercon_mj.sim import RobotKnobs

    return CalibrationResult(
        robot="r", knobs=RobotKnobs(), wheel_gain=(1.0, 1.0), wheel_gain_std=(0.001, 0.001),
        wheel_gain_ci95=((0.998, 1.002), (0.998, 1.002)), wheel_gain_std_jacobian=(0.001, 0.001),
        command_latency=0.0, pose_latency=0.0, total_delay=0.0, latency_profile={0.0: 1.0},
        speed_latency_profile={}, deadband=0.0, deadband_interval=(0.0, 0.005), deadband_profile={0.0: 1.0},
        pose_noise=0.0, pose_heading_noise=0.0, pose_dropout=0.0, motor_noise=0.0, speed_noise=0.0,
        odometry_noise=None, rms_nominal=0.0, rms_fit=0.0, segments=3, samples=100, replays=1, wall_s=0.1,
        tests={}, notes=[])
