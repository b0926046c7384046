"""A real Ctrl-C (SIGINT to the whole process group, as a terminal sends it) to `hiercon sweep` on a process
pool: nothing more starts, the running points finish and are kept, and the sweep resumes from there."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hiercon_mj.experiments.sweep import ROWS_NAME, load_sweep, read_rows, run_sweep

ROOT = Path(__file__).resolve().parents[1]
N_POINTS = 8


def _sweep_file(path: Path) -> Path:
    values = ", ".join(f"{1.0 + 0.25 * i}" for i in range(N_POINTS))
    path.write_text(
        f'name = "sigint"\nbase = "{(ROOT / "experiments" / "lab_case1.toml").as_posix()}"\n'
        'driver = "mujoco"\nseeds = [0]\n'
        # about 2 s of wall time per point: long enough that Ctrl-C lands while points are queued
        '[fixed]\n"run.duration" = 60.0\n"run.laps" = 1000\n"tracking.mode" = "hardware"\n'
        f'[[parameters]]\nkey = "tracking.goto_k_v"\nvalues = [{values}]\n', encoding="utf-8")
    return path


@pytest.mark.slow
def test_sigint_keeps_finished_points_and_resumes(tmp_path: Path) -> None:
    f = _sweep_file(tmp_path / "s.toml")
    out = tmp_path / "out"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hiercon_mj.cli", "sweep", str(f), "--out", str(out), "--workers", "2",
         "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        rows_file = out / ROWS_NAME
        while time.monotonic() < deadline and proc.poll() is None:
            if rows_file.exists() and rows_file.read_text().count("\n") >= 1:
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"the sweep ended before it could be interrupted:\n{proc.stdout.read()}"
        os.killpg(proc.pid, signal.SIGINT)  # the parent and its pool workers, like Ctrl-C in a terminal
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, output
    assert "interrupted" in output and "Traceback" not in output, output
    rows = read_rows(out)
    assert 1 <= len(rows) < N_POINTS, (len(rows), output)
    assert all(r["status"] == "ok" for r in rows), [r.get("error") for r in rows]
    # every point that started was finished and kept: no run directory without its row
    started = {p.name for p in (out / "runs").iterdir()}
    assert started == {r["point"] for r in rows}, output
    logs = {r["point"]: Path(r["run_dir"]) / "log.mcap" for r in rows}
    stamps = {k: p.stat().st_mtime_ns for k, p in logs.items()}
    assert (out / "results.parquet").is_file()

    again = run_sweep(load_sweep(f), out, workers=0, progress=False)
    assert not again.interrupted
    assert sorted(again.skipped) == sorted(logs) and len(again.ran) == N_POINTS - len(rows)
    assert {k: p.stat().st_mtime_ns for k, p in logs.items()} == stamps  # the kept points were not rerun
    assert len(read_rows(out)) == N_POINTS and all(r["status"] == "ok" for r in again.rows)
