"""Atomic run directories (runtime.rundir) and run_experiment at every moment a Ctrl-C can hit it."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
from pathlib import Path

import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiment import load_experiment
from hiercon_mj.runtime import runner
from hiercon_mj.runtime.rundir import AtomicRunDir, check_out, deferred_sigint, log_closed, require_complete
from hiercon_mj.runtime.runner import expected_end, run_experiment, with_run_options

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"figures": False, "status": lambda line: None}


def _exp(**run: object):
    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal",
                           **{k: v for k, v in run.items() if k in ("laps", "duration")})
    extra = {k: v for k, v in run.items() if k not in ("laps", "duration")}
    return exp.replace(run=dataclasses.replace(exp.run, **extra)) if extra else exp


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.glob(f".{out.name}.*"))


def test_atomic_dir_commit_and_replace(tmp_path: Path) -> None:
    out = tmp_path / "a" / "run"
    a = AtomicRunDir(out)
    rd = a.create()
    assert rd.root.name.startswith(".run.partial-") and rd.figures.is_dir() and not out.exists()
    (rd.root / "summary.json").write_text("{}", encoding="utf-8")
    (rd.root / "log.mcap").write_bytes(b"")
    assert a.commit().path == out and (out / "summary.json").is_file() and _leftovers(out) == []
    with pytest.raises(ConfigError, match="already holds a complete run; pass --force"):
        AtomicRunDir(out)
    b = AtomicRunDir(out, overwrite=True)
    (b.create().root / "summary.json").write_text('{"new": 1}', encoding="utf-8")
    b.commit()
    assert json.loads((out / "summary.json").read_text(encoding="utf-8")) == {"new": 1}
    assert _leftovers(out) == []
    c = AtomicRunDir(tmp_path / "b")
    c.create()
    c.discard()
    assert not (tmp_path / "b").exists() and _leftovers(tmp_path / "b") == []


def test_check_out_never_replaces_foreign_files(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    assert check_out(tmp_path / "empty") == tmp_path / "empty"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "log.mcap").write_bytes(b"")
    (mine / "thesis.tex").write_text("", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"holds a run and other files \(thesis.tex\)"):
        check_out(mine, overwrite=True)
    (mine / "log.mcap").unlink()
    (mine / "figures").mkdir()
    (mine / "figures" / "old.png").write_bytes(b"")
    with pytest.raises(ConfigError, match="holds figures but no run"):
        check_out(mine)


def test_a_run_joins_the_files_already_in_its_folder(tmp_path: Path) -> None:
    """A sweep writes a point's preset file into the point's folder before the run: it stays there."""
    out = tmp_path / "point"
    out.mkdir()
    (out / "preset_elisa1.toml").write_text("x = 1\n", encoding="utf-8")
    (out / "figures").mkdir()
    a = AtomicRunDir(out)
    rd = a.create()
    for name in ("config.toml", "log.mcap", "summary.json", "report.md"):
        (rd.root / name).write_text(name, encoding="utf-8")
    (rd.figures / "trajectory.png").write_bytes(b"png")
    assert a.commit().path == out
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "figures", "log.mcap", "preset_elisa1.toml",
                                                      "report.md", "summary.json"]
    assert (out / "figures" / "trajectory.png").is_file() and _leftovers(out) == []


def test_stale_partials_of_dead_processes_are_removed(tmp_path: Path) -> None:
    out = tmp_path / "run"
    dead = tmp_path / ".run.partial-999999999"  # no such process
    alive = tmp_path / f".run.partial-{os.getppid()}"
    dead.mkdir()
    alive.mkdir()
    AtomicRunDir(out).create()
    assert not dead.exists() and alive.exists()


def test_deferred_sigint_holds_and_then_raises() -> None:
    with pytest.raises(KeyboardInterrupt), deferred_sigint() as held:
        os.kill(os.getpid(), signal.SIGINT)
        assert held == [signal.SIGINT]  # still running: the signal was held back
    with deferred_sigint(reraise=False) as held:
        os.kill(os.getpid(), signal.SIGINT)
    assert held and signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.slow
def test_ctrl_c_before_the_loop_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    class Boom:
        def __init__(self, *a: object, **k: object) -> None:
            raise KeyboardInterrupt

    monkeypatch.setattr(runner, "Hierarchy", Boom)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_exp(laps=1), out_dir=out, **QUIET)
    assert not out.exists() and _leftovers(out) == []


@pytest.mark.slow
def test_ctrl_c_in_the_loop_and_in_the_figures(tmp_path: Path) -> None:
    def ctrl_c(h: object) -> None:
        raise KeyboardInterrupt

    out = tmp_path / "loop"
    res = run_experiment(_exp(laps=1), out_dir=out, events=[(3.0, ctrl_c)], **QUIET)
    assert res.run_dir == out and res.summary["verdict"] == "interrupted"
    assert require_complete(out, what="test") == out and log_closed(out / "log.mcap")

    def slow_figures(outcome: object, comps: object, folder: Path) -> dict[str, Path]:
        (folder / "trajectory.png").write_bytes(b"png")
        raise KeyboardInterrupt

    out = tmp_path / "figs"
    placed: list[tuple[object, bool]] = []
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_exp(laps=1), out_dir=out, status=lambda line: None, figures=slow_figures,
                       on_commit=lambda c, missing: placed.append((c.path, missing)))
    assert placed == [(out, True)], "the CLI says 'some figures are missing' only from this flag"
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["verdict"] == "completed" and (out / "report.md").is_file()
    assert _leftovers(out) == []


@pytest.mark.slow
def test_progress_gets_driver_time_and_the_expected_end(tmp_path: Path) -> None:
    calls: list[tuple[float, float | None]] = []
    run_experiment(_exp(duration=40.0, status_period=1e-4), out_dir=None, progress=lambda t, g: calls.append((t, g)),
                   **QUIET)
    assert len(calls) > 5 and all(g == 40.0 for _, g in calls)
    ts = [t for t, _ in calls]
    assert ts == sorted(ts) and ts[0] >= 0 and ts[-1] <= 40.0
    calls.clear()
    res = run_experiment(_exp(laps=2, status_period=1e-4), out_dir=None, progress=lambda t, g: calls.append((t, g)),
                         **QUIET)
    goals = [g for _, g in calls if g is not None]
    assert goals, "an estimate once the plan has made progress"
    late = [g for t, g in calls if g is not None and t > res.outcome.t_end / 2]
    assert all(abs(g - res.outcome.t_end) < 0.5 * res.outcome.t_end for g in late)


def test_expected_end_without_a_plan() -> None:
    exp = _exp(laps=1)
    assert expected_end(exp, object(), 5.0) is None
    assert expected_end(_exp(duration=12.0), object(), 5.0) == 12.0


def _fake_run(root: Path, verdict: str) -> None:
    """A run directory as ``run_experiment`` leaves it: a summary with ``verdict`` and a closed MCAP log
    (the magic at both ends, the test of :func:`log_closed`: MCAP spec, "Magic" — file starts and ends with
    ``0x89 MCAP0 \\r\\n``)."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "summary.json").write_text(json.dumps({"verdict": verdict, "interrupted": verdict == "interrupted"}),
                                       encoding="utf-8")
    (root / "log.mcap").write_bytes(b"\x89MCAP0\r\n" + b"records" + b"\x89MCAP0\r\n")


def _siblings(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p != out and not p.name.startswith("."))


def test_an_incomplete_rerun_never_replaces_a_complete_run(tmp_path: Path) -> None:
    """Issue 28 item 2: an interrupted (or faulted) rerun is kept beside the complete run, which stays."""
    out = tmp_path / "demo"
    _fake_run(out, "completed")
    (out / "video.mp4").write_bytes(b"old video")
    for verdict in ("interrupted", "error"):
        a = AtomicRunDir(out, overwrite=True)
        _fake_run(a.create().root, verdict)
        c = a.commit(complete=False)
        assert c.kept_previous and c.path.parent == out.parent and c.path.name.startswith(f"demo-{verdict}-")
        assert json.loads((c.path / "summary.json").read_text())["verdict"] == verdict
        assert json.loads((out / "summary.json").read_text())["verdict"] == "completed"
        assert (out / "video.mp4").read_bytes() == b"old video"
        assert c.note(out) == f" (not complete, so the previous run in {out} is kept as it was, with its video.mp4)"
        assert _leftovers(out) == []
    assert len(_siblings(out)) == 2


def test_a_complete_rerun_keeps_the_old_run_whole_when_it_holds_derived_outputs(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    _fake_run(out, "interrupted")  # an incomplete previous run is replaced by any later one ...
    a = AtomicRunDir(out, overwrite=True)
    _fake_run(a.create().root, "interrupted")
    c = a.commit(complete=False)
    assert c.path == out and not c.kept_previous and _siblings(out) == []
    (out / "calibration").mkdir()  # ... but its derived outputs are never deleted
    (out / "calibration" / "preset.toml").write_text("x = 1\n", encoding="utf-8")
    a = AtomicRunDir(out, overwrite=True)
    _fake_run(a.create().root, "completed")
    c = a.commit(complete=True)
    assert c.path == out and c.previous_moved_to is not None and c.derived == ("calibration",)
    kept = c.previous_moved_to
    assert kept.name.startswith("demo-previous-") and (kept / "calibration" / "preset.toml").is_file()
    assert json.loads((kept / "summary.json").read_text())["verdict"] == "interrupted"
    assert not (out / "calibration").exists()
    assert c.note(out) == f" (the previous run, with its calibration, is kept whole as {kept})"
    a = AtomicRunDir(out, overwrite=True)  # a previous run without derived outputs is simply replaced
    _fake_run(a.create().root, "completed")
    assert a.commit(complete=True) == type(c)(out) and _siblings(out) == [kept.name] and _leftovers(out) == []


@pytest.mark.slow
def test_interrupted_rerun_through_the_api_keeps_the_good_run(tmp_path: Path) -> None:
    """The API's interruption path (a Ctrl-C raised inside the loop) on a real rerun into the same ``out``."""
    from hiercon_mj.runtime.log import read_run

    def ctrl_c(h: object) -> None:
        raise KeyboardInterrupt

    out = tmp_path / "demo"
    first = run_experiment(_exp(laps=1), out_dir=out, **QUIET)
    assert first.summary["verdict"] == "completed" and first.committed == type(first.committed)(out)
    (out / "video.mp4").write_bytes(b"derived")
    before = (out / "summary.json").read_bytes()
    placed: list[object] = []
    res = run_experiment(_exp(laps=1), out_dir=out, events=[(3.0, ctrl_c)], overwrite=True,
                         on_commit=lambda c, missing: placed.append((c, missing)), **QUIET)
    assert res.summary["verdict"] == "interrupted" and res.run_dir != out
    assert res.run_dir.name.startswith("demo-interrupted-") and placed == [(res.committed, False)]
    assert (out / "summary.json").read_bytes() == before and (out / "video.mp4").read_bytes() == b"derived"
    log = read_run(res.run_dir)
    assert not log.truncated and len(log.robot("elisa1", "pose_true").t) > 10
