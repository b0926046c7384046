"""Real Ctrl-C (SIGINT) to `hiercon run` processes: at any moment a clean exit (130, one line, no traceback),
and `--out` holds a complete run directory or nothing (runs are written under a temporary name)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hiercon_mj.runtime.log import read_run
from hiercon_mj.runtime.rundir import require_complete

ROOT = Path(__file__).resolve().parents[1]
CH7 = str(ROOT / "experiments" / "thesis_ch7.toml")


def _start(out: Path, *extra: str) -> subprocess.Popen[str]:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "hiercon_mj.cli", "run", CH7, "--out", str(out), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True,
    )


#: Exit statuses of an interrupted run: 130, or death by SIGINT (what a shell also shows as 130). CPython
#: kills itself with SIGINT at exit when a Ctrl-C once hit code run through PyRun_* (some extension
#: modules' imports do), even though hiercon caught it and returned 130.
INTERRUPTED = (130, -signal.SIGINT)


def _partials(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}.partial-*"))


@pytest.mark.slow
def test_sigint_to_hiercon_run_keeps_the_log_and_reports_interrupted(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _start(out, "--driver", "mujoco", "--laps", "1000", "--no-figures")
    try:
        # Wait until the run is under way: its log (in the temporary directory) has grown past its header and
        # then grown again. The log is flushed once per second of wall time, so on a loaded machine the first
        # flush can hold less than a second of simulated time; the second one comes after at least one more.
        deadline = time.monotonic() + 120
        first_size = 0
        while time.monotonic() < deadline and proc.poll() is None:
            logs = [p / "log.mcap" for p in _partials(out) if (p / "log.mcap").exists()]
            size = logs[0].stat().st_size if logs else 0
            if not first_size and size > 50_000:
                first_size = size
            elif first_size and size > first_size:
                break
            time.sleep(0.2)
        assert proc.poll() is None, f"run ended before it could be interrupted:\n{proc.stdout.read()}"
        assert not out.exists(), "a run in progress is not at its final name"
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode in INTERRUPTED, output
    assert "Traceback" not in output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["verdict"] == "interrupted"
    assert (out / "report.md").is_file() and not _partials(out)
    run = read_run(out)
    assert not run.truncated, "the log must be closed properly on Ctrl-C"
    poses = run.robot("elisa1", "pose_true")
    assert len(poses.t) > 100 and poses.t[-1] > 1.0
    wheels = run.robot("elisa1", "wheels")
    assert wheels["left"][-1] == 0.0 and wheels["right"][-1] == 0.0, "robots are stopped at the end"


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.3, 1.0, 2.0, 3.0, 4.5])
def test_sigint_at_any_moment_leaves_a_complete_run_or_nothing(tmp_path: Path, delay: float) -> None:
    """Ctrl-C during the imports, the set-up (sets, automaton, MuJoCo model), the run and its end."""
    out = tmp_path / "run"
    proc = _start(out, "--driver", "ideal", "--laps", "1000", "--quiet")
    try:
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode in INTERRUPTED, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output, output
    assert "interrupted" in output
    assert not _partials(out), "no temporary directory is left behind"
    if out.exists():  # the loop had started: a complete run directory, summary saying so
        assert require_complete(out, what="test") == out
        summary = json.loads((out / "summary.json").read_text())
        assert summary["verdict"] == "interrupted" and (out / "report.md").is_file()
    else:
        assert "nothing written" in output or "interrupted" in output


@pytest.mark.slow
def test_sigint_to_a_demo_rerun_keeps_the_previous_run_and_its_video(tmp_path: Path) -> None:
    """Issue 28 item 2's reproducer: ``hiercon demo --out D; hiercon video D; hiercon demo --out D & kill -INT``.

    The previous run and its derived ``video.mp4`` (a stand-in file: what matters is that a later run never
    deletes it) survive; the interrupted rerun is kept beside it with a readable, closed log, and the one
    ``run directory:`` line names both.
    """
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONPATH=str(ROOT))
    demo = [sys.executable, "-m", "hiercon_mj.cli", "demo", "--driver", "ideal", "--quiet"]
    out = tmp_path / "demo"
    first = subprocess.run([*demo, "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0, first.stdout + first.stderr
    (out / "video.mp4").write_bytes(b"the video of the first run")
    before = (out / "summary.json").read_bytes()
    proc = subprocess.Popen([*demo, "--out", str(out), "--laps", "1000"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env, text=True)
    try:
        deadline = time.monotonic() + 120  # wait until the rerun's log has grown past its header
        while time.monotonic() < deadline and proc.poll() is None:
            logs = [p / "log.mcap" for p in _partials(out) if (p / "log.mcap").exists()]
            if logs and logs[0].stat().st_size > 50_000:
                break
            time.sleep(0.2)
        assert proc.poll() is None, f"rerun ended before it could be interrupted:\n{proc.stdout.read()}"
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode in INTERRUPTED, output
    assert (out / "summary.json").read_bytes() == before, "the previous run is untouched"
    assert (out / "video.mp4").read_bytes() == b"the video of the first run"
    kept = sorted(tmp_path.glob("demo-interrupted-*"))
    assert len(kept) == 1 and not _partials(out), sorted(p.name for p in tmp_path.iterdir())
    line = [x for x in output.splitlines() if x.startswith("run directory:")]
    assert line == [f"run directory: {kept[0]} (not complete, so the previous run in {out} is kept as it was, "
                    "with its video.mp4)"], output
    assert json.loads((kept[0] / "summary.json").read_text())["verdict"] == "interrupted"
    assert "spec satisfied: not judged" in output
    log = read_run(require_complete(kept[0], what="test"))
    assert not log.truncated and len(log.robot("elisa1", "pose_true").t) > 100
