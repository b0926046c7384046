"""Sim-to-real comparison: a 'recorded' MuJoCo run with a worn robot against ideal/nominal/calibrated sims."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiment import experiment_from_dict, load_experiment
from hiercon_mj.experiments.compare import compare_run
from hiercon_mj.experiments.replay import load_replay_data
from hiercon_mj.runtime.runner import run_experiment, with_run_options

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s hardware-mode run of lab_case1 on a MuJoCo robot with the 'worn' preset (the 'real' robot)."""
    d = load_experiment(EXPERIMENTS / "lab_case1.toml").to_dict()
    d["tracking"]["mode"] = "hardware"
    d["robots"][0]["preset"] = "worn"
    d["run"]["status_period"] = 0.0
    exp = with_run_options(experiment_from_dict(d), driver="mujoco", duration=4.0)
    out = tmp_path_factory.mktemp("rec") / "run"
    run_experiment(exp, out_dir=out, figures=False)
    return out


@pytest.mark.slow
def test_the_true_preset_closes_the_gap(recorded: Path, tmp_path: Path) -> None:
    comp = compare_run(recorded, tmp_path / "cmp", preset="worn", segment_s=1.0)
    r = {face: comp.replay[face]["elisa1"] for face in ("ideal", "nominal", "calibrated")}
    # with the robot's own knobs the open-loop replay only differs by the worn robot's noise
    assert r["calibrated"]["rms_m"] < 0.25 * r["nominal"]["rms_m"]
    assert r["calibrated"]["rms_m"] < 0.25 * r["ideal"]["rms_m"]
    assert r["calibrated"]["segment_rms_m"] < r["nominal"]["segment_rms_m"]
    assert set(comp.closed_loop) == {"ideal", "nominal", "calibrated"}
    for face, d in comp.closed_loop.items():
        assert d["verdict"] == "duration", face
        assert isinstance(d["P1.margin"], float) and isinstance(comp.differences[face]["P1.margin"], float)
    assert comp.recorded["verdict"] == "duration"
    report = (tmp_path / "cmp" / "report.md").read_text()
    assert "Closed-loop re-run" in report and "| calibrated | elisa1 |" in report
    assert (tmp_path / "cmp" / "figures" / "pose_error.png").stat().st_size > 1000
    assert (tmp_path / "cmp" / "figures" / "margins.png").stat().st_size > 1000


@pytest.mark.slow
def test_progress_has_its_total_up_front(recorded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The work (replays, closed-loop re-run) is counted in simulated seconds, its total known before
    anything runs: the bar of `hiercon compare` has an ETA."""
    from hiercon_mj.experiments.compare import REPLAY_COST
    from hiercon_mj.runtime.log import read_run

    calls: list[tuple[float, float, str]] = []
    compare_run(recorded, tmp_path / "p", preset="worn", faces=("nominal",), segment_s=1.0,
                progress=lambda done, total, stage: calls.append((done, total, stage)))
    run = read_run(recorded)
    replay_s = load_replay_data(run, "elisa1").duration
    expected = 2 * REPLAY_COST * replay_s + run.summary["metrics"]["sim_s"]  # replay + re-anchored, re-run
    assert len({t for _, t, _ in calls}) == 1 and calls[0][1] == pytest.approx(expected)
    done = [d for d, _, _ in calls]
    assert done == sorted(done) and done[0] == 0.0 and calls[-1][0] == pytest.approx(expected)
    stages = [s for _, _, s in calls]
    assert "replay nominal elisa1" in stages and "closed loop nominal" in stages and stages[-1] == "done"

    from hiercon_mj.cli import main

    argv = ["compare", str(recorded), "--preset", "worn", "--no-closed-loop", "--faces", "nominal"]
    monkeypatch.setenv("HIERCON_PROGRESS", "1")  # stands for a terminal
    assert main([*argv, "--out", str(tmp_path / "bar")]) == 0
    err = capsys.readouterr().err
    assert "compare: 100%|" in err and "<" in err
    monkeypatch.delenv("HIERCON_PROGRESS")  # pytest's stderr is not a terminal: no bar
    assert main([*argv, "--out", str(tmp_path / "nobar")]) == 0
    assert "%|" not in capsys.readouterr().err


@pytest.mark.slow
def test_unknown_face_is_named(recorded: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="'webots'"):
        compare_run(recorded, tmp_path / "x", faces=("webots",))


@pytest.mark.slow
def test_cli_compare_and_calibrate(recorded: Path, tmp_path: Path) -> None:
    from hiercon_mj.cli import main

    assert main(["compare", str(recorded), "--preset", "worn", "--out", str(tmp_path / "c"), "--no-closed-loop",
                 "--faces", "nominal,calibrated"]) == 0
    assert "| nominal | elisa1 |" in (tmp_path / "c" / "report.md").read_text()
    from hiercon_mj.experiments.synthetic import synthetic_run
    from hiercon_mj.sim import RobotKnobs, load_preset

    log = synthetic_run(tmp_path / "syn", RobotKnobs(wheel_gain=(0.9, 1.0), command_latency=0.01), duration=3.0)
    assert main(["calibrate", str(log), "--out", str(tmp_path / "k"), "--latency-max", "0.02",
                 "--deadband-max", "0.0", "--bootstrap", "20", "--segment", "1.0"]) == 0
    k = load_preset(tmp_path / "k" / "elisa1" / "preset.toml")
    assert k.wheel_gain == pytest.approx((0.9, 1.0), abs=0.01) and k.command_latency == pytest.approx(0.01)
    assert main(["calibrate", str(tmp_path / "nothing")]) == 2
