"""Calibration results say what they measured (issue 27 items 2 and 3; hiercon_mj/experiments/calibrate.py,
hiercon_mj/experiments/calibrate_noise.py): every knob is fitted (value, interval, test), not identifiable
(why) or a prior (named preset); fits on logs made by the project's own MuJoCo driver with known knobs hold
the truth in their intervals; the noise-free nominal demo comes back with every noise 0; an asymmetric
deadband is fitted per wheel.

The truth of a synthetic log is the knobs its driver was given (hiercon_mj/experiments/synthetic.py
``synthetic_run``), not anything the fit computes; the dropout count is recounted from the log file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.experiments.calibrate import calibrate, calibration_table, write_calibration
from hiercon_mj.experiments.calibrate_noise import STATUSES, dropout_fit, pose_noise_fit
from hiercon_mj.experiments.replay import load_replay_data
from hiercon_mj.experiments.synthetic import synthetic_run
from hiercon_mj.sim import RobotKnobs, load_preset

NOISES = ("pose_noise", "pose_heading_noise", "pose_dropout", "motor_noise", "speed_noise", "odometry_noise")
#: The issue's worn robot: deadband 15 mm/s, pose noise 2 mm, motor noise 0.04, dropout 0.4 %.
WORN = RobotKnobs(wheel_gain=(0.95, 1.02), deadband=0.015, command_latency=0.04, motor_noise=0.04,
                  pose_noise=0.002, pose_heading_noise=0.02, pose_dropout=0.004)


def _inside(fit: object, truth: float, *, half_open: bool = False) -> bool:
    lo, hi = fit.ci95  # type: ignore[attr-defined]
    return (lo < truth <= hi + 1e-12) if half_open else (lo - 1e-12 <= truth <= hi + 1e-12)


def test_dropout_interval_is_the_exact_binomial_one() -> None:
    """Closed forms of the Clopper–Pearson interval: k = 0 of n gives [0, 1 − 0.025^(1/n)]; k = n gives
    [0.025^(1/n), 1]."""
    f = dropout_fit(np.ones(821, bool))
    assert f.value == 0.0 and f.ci95 == pytest.approx((0.0, 1.0 - 0.025 ** (1 / 821)))
    f = dropout_fit(np.zeros(40, bool))
    assert f.value == 1.0 and f.ci95 == pytest.approx((0.025 ** (1 / 40), 1.0))
    f = dropout_fit(np.r_[np.zeros(3, bool), np.ones(997, bool)])
    assert f.value == 0.003 and f.ci95[0] < 0.003 < f.ci95[1]


def test_pose_noise_estimator_on_white_noise_and_on_a_noise_free_track() -> None:
    """White noise of σ = 2 mm / 0.02 rad on a track the replay matches: the interval holds σ. The same
    track without noise, its residual only the replay's own floor (the same size as the floor measured on
    a noise-free log): 0, not a small positive value."""
    rng = np.random.default_rng(5)
    M = 1200
    t = np.linspace(0.0, 12.0, M)
    track = np.column_stack([0.1 * np.sin(t), 0.1 * np.cos(t), t])
    seg = np.repeat(np.arange(6), M // 6)
    valid = np.ones(M, bool)
    floor_err = 1e-6 * rng.standard_normal((M, 3))  # the replay's mismatch: 1 µm / 1 µrad
    floors = [(2 * 1e-12, 2 * 1e-12)] * 4  # its statistic: var of differences = 2 σ²
    noisy = track + np.column_stack([0.002 * rng.standard_normal((M, 2)), 0.02 * rng.standard_normal(M)])
    pn, hn = pose_noise_fit(noisy, track, valid, seg, floors)
    assert pn.status == "fitted" and _inside(pn, 0.002) and pn.value == pytest.approx(0.002, rel=0.1)
    assert _inside(hn, 0.02) and hn.value == pytest.approx(0.02, rel=0.1)
    pn0, hn0 = pose_noise_fit(track + floor_err, track, valid, seg, floors)
    assert pn0.value == 0.0 and hn0.value == 0.0 and "not resolved" in pn0.test


@pytest.fixture(scope="module")
def worn(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path, Path]:
    root = tmp_path_factory.mktemp("worn")
    run = synthetic_run(root / "run", WORN, duration=12.0, seed=1)
    res = calibrate(load_replay_data(run), latency_max=0.06, deadband_max=0.03, bootstrap=100, seed=0)
    return res, run, root


def test_worn_robot_fit_holds_the_truth_in_its_intervals(worn: tuple[object, Path, Path]) -> None:
    res, run, root = worn
    fits = res.knob_fits
    assert set(fits) >= {"wheel_gain.left", "wheel_gain.right", "deadband.left", "deadband.right", *NOISES}
    for key, truth in (("wheel_gain.left", 0.95), ("wheel_gain.right", 1.02), ("pose_noise", 0.002),
                       ("pose_heading_noise", 0.02), ("motor_noise", 0.04), ("pose_dropout", 0.004)):
        assert fits[key].status == "fitted", key
        assert _inside(fits[key], truth), (key, fits[key].ci95)
        assert fits[key].value > 0, key
    for side in ("left", "right"):  # the identifiable interval (L_k, L_k+1] holds 15 mm/s
        assert fits[f"deadband.{side}"].status == "fitted"
        assert _inside(fits[f"deadband.{side}"], 0.015, half_open=True), fits[f"deadband.{side}"].ci95
    assert res.command_latency == pytest.approx(0.04, abs=1e-9)
    for key in ("speed_noise", "odometry_noise"):  # absent in the truth: 0, never a small positive value
        assert fits[key].status == "fitted" and fits[key].value == 0.0, (key, fits[key])
    # the dropout is the count of invalid samples in the log file, recounted here
    from hiercon_mj.runtime.log import read_run

    valid = np.asarray(read_run(run).topic("/robot/elisa1/pose_observed")["valid"], bool)
    assert fits["pose_dropout"].value == pytest.approx(np.sum(~valid) / valid.size, abs=1e-12)
    # every written file says the same: status per knob in the table, values in the preset
    paths = write_calibration(res, root / "cal", source=str(run))
    df = calibration_table(root / "cal")
    assert set(df["status"]) <= set(STATUSES) and df["status"].notna().all()
    by = {(r.knob, r.wheel if isinstance(r.wheel, str) else None): r for r in df.itertuples()}
    assert by[("pose_dropout", None)].status == "fitted"
    assert by[("pose_dropout", None)].value == pytest.approx(fits["pose_dropout"].value)
    assert by[("radius_scale", None)].status == "not identifiable"
    knobs = load_preset(paths["preset"])
    assert knobs.pose_dropout == pytest.approx(fits["pose_dropout"].value)
    assert knobs.deadband == pytest.approx((fits["deadband.left"].value, fits["deadband.right"].value))
    report = paths["report"].read_text()
    assert "| pose_dropout | fitted |" in report and "counted:" in report
    assert "| wheel_speed_max | prior |" in report and "from the base preset 'nominal'" in report


def test_asymmetric_deadband_is_fitted_per_wheel_and_skipped_fits_are_priors(tmp_path: Path) -> None:
    """Left 5, right 20 mm/s: each wheel's identifiable interval holds its own deadband (a common
    deadband cannot: no one interval holds both). Without the noise fits (the manoeuvre's default), the
    wheel noise levels are priors from the named base preset, while the dropout is counted anyway."""
    knobs = RobotKnobs(wheel_gain=(0.97, 1.01), deadband=(0.005, 0.02), command_latency=0.02,
                       pose_noise=0.001, pose_heading_noise=0.01, motor_noise=0.02, pose_dropout=0.01)
    run = synthetic_run(tmp_path / "run", knobs, duration=10.0, seed=3)
    res = calibrate(load_replay_data(run), latency_max=0.04, deadband_max=0.03, bootstrap=30, seed=0, noise=False,
                    base_name="nominal")
    left, right = res.knob_fits["deadband.left"], res.knob_fits["deadband.right"]
    assert left.status == right.status == "fitted"
    assert _inside(left, 0.005, half_open=True) and left.ci95[1] <= 0.005 + 1e-12, left
    assert _inside(right, 0.02, half_open=True) and right.ci95[0] >= 0.01, right
    assert res.deadband[1] > res.deadband[0]
    assert not _inside(right, 0.005, half_open=True)  # the right wheel is not the left one
    for key in ("motor_noise", "speed_noise", "odometry_noise"):
        f = res.knob_fits[key]
        assert f.status == "prior" and "'nominal'" in f.reason and f.value == 0.0, f
    assert res.knob_fits["pose_dropout"].status == "fitted" and res.knob_fits["pose_dropout"].value > 0
    assert _inside(res.knob_fits["pose_dropout"], 0.01)
    assert _inside(res.knob_fits["pose_noise"], 0.001)


@pytest.mark.slow
def test_noise_free_demo_calibrates_back_to_the_nominal_robot(tmp_path: Path) -> None:
    """``hiercon demo`` then ``hiercon calibrate`` on it: the nominal robot, every noise 0 (fitted, with an
    upper bound) or not identifiable — the earlier fit wrote motor noise 0.00286 and speed noise 6e-5 m/s."""
    from hiercon_mj.cli import main

    assert main(["demo", "--out", str(tmp_path / "demo"), "--quiet"]) == 0
    assert main(["calibrate", str(tmp_path / "demo"), "--out", str(tmp_path / "cal"), "--bootstrap", "100"]) == 0
    k = load_preset(tmp_path / "cal" / "elisa1" / "preset.toml")
    for name in NOISES:
        assert getattr(k, name) == 0.0, name
    assert k.command_latency == k.pose_latency == 0.0 and k.deadband == (0.0, 0.0)
    assert k.wheel_gain == pytest.approx((1.0, 1.0), abs=1e-4)
    df = calibration_table(tmp_path / "cal" / "elisa1")
    for name in NOISES:
        row = df[df.knob == name].iloc[0]
        assert row.status in ("fitted", "not identifiable"), name
        assert row.status != "fitted" or row.value == 0.0, name
        assert not (isinstance(row.evidence, str) and "noise resolved" in row.evidence), name
    assert math.isfinite(float(df[df.knob == "motor_noise"].iloc[0].ci95_high))


def test_noise_flag_belongs_to_the_manoeuvre(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hiercon_mj.cli import main

    assert main(["calibrate", str(tmp_path), "--noise"]) == 2
    assert "--noise belongs to --manoeuvre" in capsys.readouterr().err
