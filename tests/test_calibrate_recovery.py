"""Calibration recovers hidden knobs from a synthetic log made with them (stated tolerances), writes 0 for
absent effects, and refuses logs it cannot calibrate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.calibrate import (
    STAGE_WEIGHTS,
    autocorrelation_time,
    calibrate,
    deadband_candidates,
    lr_test,
    write_calibration,
)
from hiercon_mj.experiments.replay import Replayer, load_replay_data, pose_residuals
from hiercon_mj.experiments.synthetic import synthetic_run
from hiercon_mj.sim import RobotKnobs, load_preset

HIDDEN = RobotKnobs(wheel_gain=(0.93, 1.04), deadband=0.012, command_latency=0.03, motor_noise=0.02,
                    pose_noise=0.001, pose_heading_noise=0.01, pose_dropout=0.02, speed_noise=0.003,
                    pose_latency=0.01, odometry_noise=0.02)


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


@pytest.mark.slow
def test_calibration_recovers_hidden_knobs(synthetic: Path, tmp_path: Path) -> None:
    data = load_replay_data(synthetic)
    res = calibrate(data, latency_max=0.05, deadband_max=0.02, segment_s=1.5, bootstrap=100, seed=0)
    # the truth lies in the stated 95 % intervals; latency exact (whole command periods); deadband: the
    # truth lies in the identifiable interval; noise levels within 30 % (motor 40 %)
    for (lo, hi), true in zip(res.wheel_gain_ci95, HIDDEN.wheel_gain, strict=True):
        assert lo <= true <= hi
        assert hi - lo < 0.06  # 6 s of log, 4 segments, 2 % motor noise: an honest interval is this wide
    assert res.command_latency == pytest.approx(HIDDEN.command_latency, abs=1e-9)
    # the poses see command + pose-source latency; the wheel speeds split them
    assert res.total_delay == pytest.approx(0.04, abs=1e-9)
    assert res.pose_latency == pytest.approx(HIDDEN.pose_latency, abs=1e-9)
    assert all(res.tests[k].significant for k in ("total_delay", "command_latency", "deadband"))
    # a 2 % motor noise in 6 s of log is found in about half of such runs (the segment bootstrap's power;
    # README): when it is not, the fit says 0 and the notes say the odometry figure is an upper bound
    assert res.tests["motor_noise"].significant == (res.motor_noise > 0)
    for w in (0, 1):  # per wheel (issue 27): both wheels have the hidden 12 mm/s
        lo, hi = res.deadband_interval[w]
        assert lo < HIDDEN.deadband[w] <= hi and hi - lo <= 0.0050001
    assert res.pose_noise == pytest.approx(HIDDEN.pose_noise, rel=0.3)
    assert res.pose_heading_noise == pytest.approx(HIDDEN.pose_heading_noise, rel=0.3)
    assert res.pose_dropout == pytest.approx(HIDDEN.pose_dropout, abs=0.02)
    if res.tests["motor_noise"].significant:
        assert res.motor_noise == pytest.approx(HIDDEN.motor_noise, rel=0.4)
    assert res.speed_noise == pytest.approx(HIDDEN.speed_noise, rel=0.3)
    assert res.odometry_noise == pytest.approx(HIDDEN.odometry_noise, rel=0.3)
    assert res.knobs.odometry_noise == res.odometry_noise
    assert res.rms_fit < 0.3 * res.rms_nominal
    # the plain Gauss-Newton error ignores the correlation within segments: never wider than the stated one
    assert all(j <= s for j, s in zip(res.wheel_gain_std_jacobian, res.wheel_gain_std, strict=True))
    assert min(res.latency_profile, key=res.latency_profile.get) == res.total_delay
    assert min(res.speed_latency_profile, key=res.speed_latency_profile.get) == res.command_latency
    assert any("top wheel speed not fitted" in n for n in res.notes)
    paths = write_calibration(res, tmp_path / "cal", source=str(synthetic))
    loaded = load_preset(paths["preset"])
    assert loaded == res.knobs
    assert paths["figure"].stat().st_size > 1000
    report = paths["report"].read_text()
    assert "| total_delay | fitted |" in report and "95 %" in report and "| odometry_noise |" in report


@pytest.mark.slow
def test_absent_effects_are_written_as_zero(tmp_path: Path) -> None:
    """No latency, no deadband, no motor noise, no odometry noise: the fit says 0 for each, not the best grid
    point (which a noisy log always has somewhere above 0)."""
    knobs = RobotKnobs(wheel_gain=(0.96, 1.03), pose_noise=0.001, pose_heading_noise=0.01, speed_noise=0.003)
    data = load_replay_data(synthetic_run(tmp_path / "r", knobs, duration=6.0, seed=7))
    seen: list[tuple[float, str]] = []
    res = calibrate(data, latency_max=0.05, deadband_max=0.02, segment_s=1.5, bootstrap=100, seed=0,
                    progress=lambda f, stage: seen.append((f, stage)))
    # the progress (the bar of `hiercon calibrate`) goes through the fit's stages, from 0 to 1, never back
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and seen[-1] == (1.0, "done") and fractions == sorted(fractions)
    assert list(dict.fromkeys(s for _, s in seen)) == [*STAGE_WEIGHTS, "done"]
    assert len({f for f, s in seen if s == "delay/deadband"}) > 3  # it moves within the grid profiles
    assert res.total_delay == 0.0 and res.command_latency == 0.0 and res.pose_latency == 0.0
    assert res.deadband == (0.0, 0.0) and res.deadband_interval[0][0] == res.deadband_interval[1][0] == 0.0
    assert res.motor_noise == 0.0 and not res.tests["motor_noise"].significant
    assert res.odometry_noise is not None and res.odometry_noise < 0.004
    for k in ("total_delay", "deadband"):
        assert not res.tests[k].significant and res.tests[k].statistic < res.tests[k].threshold
    for (lo, hi), true in zip(res.wheel_gain_ci95, knobs.wheel_gain, strict=True):
        assert lo <= true <= hi


def test_lr_test_and_autocorrelation_time_closed_forms() -> None:
    # white residuals: tau ~ 1; an AR(1) series with coefficient a has tau = (1 + a) / (1 - a)
    rng = np.random.default_rng(0)
    seg = np.zeros(20000, dtype=int)
    assert autocorrelation_time(rng.standard_normal((20000, 1)), seg) == pytest.approx(1.0, abs=0.05)
    a = 0.8
    x = np.zeros(20000)
    for i in range(1, len(x)):
        x[i] = a * x[i - 1] + rng.standard_normal()
    assert autocorrelation_time(x[:, None], seg, max_lag=500) == pytest.approx((1 + a) / (1 - a), rel=0.15)
    # LR: (SSE0 - SSE1) / (sigma2 tau) against the chi2(1) quantile at 1 - alpha/m
    t = lr_test("x", 130.0, 100.0, sigma2=1.0, tau=3.0, candidates=1, best=0.02)
    assert t.statistic == pytest.approx(10.0) and t.threshold == pytest.approx(6.6349, abs=1e-3) and t.significant
    t = lr_test("x", 130.0, 100.0, sigma2=1.0, tau=6.0, candidates=1, best=0.02)
    assert not t.significant and t.selected == 0.0 and t.best == 0.02


def test_deadband_candidates_follow_the_quantized_levels(synthetic: Path) -> None:
    data = load_replay_data(synthetic)
    cands = deadband_candidates(data, 0.02)
    assert cands[0] == (0.0, (0.0, cands[1][1][0]))
    for value, (lo, hi) in cands[1:]:
        assert lo < value <= hi
        assert abs(lo / 0.005 - round(lo / 0.005)) < 1e-6  # radio steps of 5 mm/s


@pytest.mark.slow
def test_bad_inputs_are_named(synthetic: Path, tmp_path: Path) -> None:
    data = load_replay_data(synthetic)
    with pytest.raises(ConfigError, match="too short"):
        calibrate(data, segment_s=10.0)
    with pytest.raises(ConfigError, match="latency_max"):
        calibrate(data, latency_max=-1.0)
    with pytest.raises(ConfigError, match="bootstrap"):
        calibrate(data, bootstrap=5)
    with pytest.raises(ConfigError, match="robot 'nobody'"):
        load_replay_data(synthetic, robot="nobody")
    with pytest.raises(FileNotFoundError):
        load_replay_data(tmp_path / "missing")


@pytest.mark.slow
def test_refuses_a_log_without_excitation(tmp_path: Path) -> None:
    t = np.arange(0.0, 4.0, 0.01)
    still = synthetic_run(tmp_path / "still", RobotKnobs(), duration=4.0, commands=(t, np.zeros((len(t), 2))))
    with pytest.raises(ConfigError, match=r"too little excitation.*0\.0 s of commanded motion"):
        calibrate(load_replay_data(still))


@pytest.mark.slow
def test_refuses_ideal_driver_and_truncated_logs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a run it cannot calibrate is bad input: exit status 2
    from hiercon_mj.cli import main
    from hiercon_mj.experiments.config import load_experiment
    from hiercon_mj.runtime.log import RunDirectory, RunLogWriter
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    exp = with_run_options(load_experiment(Path(__file__).resolve().parents[1] / "experiments" / "thesis_ch7.toml"),
                           driver="ideal", duration=4.0)
    run_experiment(exp, out_dir=tmp_path / "ideal", figures=False, status=lambda _line: None)
    with pytest.raises(ConfigError, match="ideal driver"):
        calibrate(load_replay_data(tmp_path / "ideal"))
    assert main(["calibrate", str(tmp_path / "ideal"), "--out", str(tmp_path / "k")]) == 2
    assert "ideal driver" in capsys.readouterr().err
    # a stub log (a run stopped before its first message): refused, not "done" with nothing written
    rd = RunDirectory(tmp_path / "stub").create()
    with RunLogWriter(rd.log):
        pass
    assert main(["calibrate", str(tmp_path / "stub"), "--out", str(tmp_path / "k2")]) == 2
    assert "no robot data" in capsys.readouterr().err
    assert not (tmp_path / "k2").exists()
    assert main(["compare", str(tmp_path / "stub"), "--out", str(tmp_path / "c2")]) == 2
    assert "no robot data" in capsys.readouterr().err


@pytest.mark.slow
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


@pytest.mark.slow
def test_calibration_table_is_parquet_with_units(synthetic: Path, tmp_path: Path) -> None:
    """calibration.parquet holds every fitted knob as written in calibration.json, with units."""
    import json

    from hiercon_mj.experiments.calibrate import calibration_table

    data = load_replay_data(synthetic)
    res = calibrate(data, latency_max=0.05, deadband_max=0.02, segment_s=1.5, bootstrap=30, seed=0)
    paths = write_calibration(res, tmp_path / "cal", source=str(synthetic))
    df = calibration_table(tmp_path / "cal")
    saved = json.loads(paths["json"].read_text())
    by = {(r.knob, r.wheel if isinstance(r.wheel, str) else None): r for r in df.itertuples()}
    for i, side in enumerate(("left", "right")):
        r = by[("wheel_gain", side)]
        assert r.value == pytest.approx(saved["wheel_gain"][i]) and r.unit == "1"
        assert (r.ci95_low, r.ci95_high) == pytest.approx(tuple(saved["wheel_gain_ci95"][i]))
    assert by[("command_latency", None)].value == pytest.approx(saved["command_latency"])
    assert by[("command_latency", None)].unit == "s"
    assert by[("deadband", "left")].unit == "m/s" and by[("pose_noise", None)].unit == "m"
    for side in ("left", "right"):
        assert bool(by[("deadband", side)].significant) == saved["tests"][f"deadband.{side}"]["significant"]
    assert df.attrs["units"]["value"] == "see `unit`" and df.attrs["units"]["knob"] is None
