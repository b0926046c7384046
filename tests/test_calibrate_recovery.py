"""Calibration recovers hidden knobs from a synthetic log made with them (stated tolerances)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.calibrate import calibrate, deadband_candidates, write_calibration
from hiercon_mj.experiments.replay import Replayer, load_replay_data, pose_residuals
from hiercon_mj.experiments.synthetic import synthetic_run
from hiercon_mj.sim import RobotKnobs, load_preset

HIDDEN = RobotKnobs(wheel_gain=(0.93, 1.04), deadband=0.012, command_latency=0.03, motor_noise=0.02,
                    pose_noise=0.001, pose_heading_noise=0.01, pose_dropout=0.02, speed_noise=0.003,
                    pose_latency=0.01)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic_run(tmp_path_factory.mktemp("syn") / "run", HIDDEN, duration=6.0, seed=4)


def test_exact_knobs_replay_the_noise_free_log_exactly(tmp_path: Path) -> None:
    knobs = RobotKnobs(wheel_gain=(0.97, 1.01), deadband=0.01, command_latency=0.02)
    data = load_replay_data(synthetic_run(tmp_path / "r", knobs, duration=3.0, seed=2))
    open_loop = Replayer(data, segment_s=float("inf"))
    r = pose_residuals(data, open_loop.run(knobs))
    assert abs(r).max() < 1e-9  # same commands, same times, same knobs: the same physics
    r_wrong = pose_residuals(data, open_loop.run(knobs.replace(command_latency=0.03)))
    assert abs(r_wrong).max() > 1e-4


def test_calibration_recovers_hidden_knobs(synthetic: Path, tmp_path: Path) -> None:
    data = load_replay_data(synthetic)
    res = calibrate(data, latency_max=0.05, deadband_max=0.02, segment_s=1.5, bootstrap=100, seed=0)
    # tolerances: gains 1 % (motor noise biases them by ~0.3 %), latency exact (whole command periods),
    # deadband: the truth lies in the identifiable interval; noise levels within 30 % (motor 40 %)
    assert res.wheel_gain == pytest.approx(HIDDEN.wheel_gain, abs=0.01)
    assert res.command_latency == pytest.approx(HIDDEN.command_latency, abs=1e-9)
    # the poses see command + pose-source latency; the wheel speeds split them
    assert res.total_delay == pytest.approx(0.04, abs=1e-9)
    assert res.pose_latency == pytest.approx(HIDDEN.pose_latency, abs=1e-9)
    lo, hi = res.deadband_interval
    assert lo < HIDDEN.deadband <= hi and hi - lo <= 0.0050001
    assert res.pose_noise == pytest.approx(HIDDEN.pose_noise, rel=0.3)
    assert res.pose_heading_noise == pytest.approx(HIDDEN.pose_heading_noise, rel=0.3)
    assert res.pose_dropout == pytest.approx(HIDDEN.pose_dropout, abs=0.02)
    assert res.motor_noise == pytest.approx(HIDDEN.motor_noise, rel=0.4)
    assert res.speed_noise == pytest.approx(HIDDEN.speed_noise, rel=0.3)
    assert res.rms_fit < 0.3 * res.rms_nominal
    assert all(0 < s < 0.01 for s in res.wheel_gain_std + res.wheel_gain_std_bootstrap)
    assert min(res.latency_profile, key=res.latency_profile.get) == res.total_delay
    assert min(res.speed_latency_profile, key=res.speed_latency_profile.get) == res.command_latency
    paths = write_calibration(res, tmp_path / "cal", source=str(synthetic))
    loaded = load_preset(paths["preset"])
    assert loaded == res.knobs
    assert paths["figure"].stat().st_size > 1000


def test_deadband_candidates_follow_the_quantized_levels(synthetic: Path) -> None:
    data = load_replay_data(synthetic)
    cands = deadband_candidates(data, 0.02)
    assert cands[0] == (0.0, (0.0, cands[1][1][0]))
    for value, (lo, hi) in cands[1:]:
        assert lo < value <= hi
        assert abs(lo / 0.005 - round(lo / 0.005)) < 1e-6  # radio steps of 5 mm/s


def test_bad_inputs_are_named(synthetic: Path, tmp_path: Path) -> None:
    data = load_replay_data(synthetic)
    with pytest.raises(ConfigError, match="too short"):
        calibrate(data, segment_s=10.0)
    with pytest.raises(ConfigError, match="latency_max"):
        calibrate(data, latency_max=-1.0)
    with pytest.raises(ConfigError, match="robot 'nobody'"):
        load_replay_data(synthetic, robot="nobody")
    with pytest.raises(FileNotFoundError):
        load_replay_data(tmp_path / "missing")


def test_reused_driver_replays_like_a_fresh_one(synthetic: Path) -> None:
    data = load_replay_data(synthetic)
    reused = Replayer(data, segment_s=1.5)
    fresh = Replayer(data, segment_s=1.5, reuse_driver=False)
    for k in (HIDDEN, RobotKnobs(), HIDDEN.replace(radius_scale=(0.97, 1.0), wheel_speed_max=(100.0, 140.0)), HIDDEN):
        a, b = reused.run(k, seed=3, speeds=True), fresh.run(k, seed=3, speeds=True)
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.speeds, b.speeds)
    reused.close()
    fresh.close()
