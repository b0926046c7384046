"""A real Ctrl-C (SIGINT) to a running `hiercon run` process: clean exit, log intact, summary says so."""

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

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_sigint_to_hiercon_run_keeps_the_log_and_reports_interrupted(tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hiercon_mj.cli", "run", str(ROOT / "experiments" / "thesis_ch7.toml"),
         "--driver", "mujoco", "--laps", "1000", "--out", str(out), "--no-figures"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True,
    )
    try:
        # Wait until the run is under way (the log has been created and has grown past its header).
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            log = out / "log.mcap"
            if log.exists() and log.stat().st_size > 50_000:
                break
            time.sleep(0.2)
        assert proc.poll() is None, f"run ended before it could be interrupted:\n{proc.stdout.read()}"
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode in (0, 130), output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["verdict"] == "interrupted"
    run = read_run(out)
    assert not run.truncated, "the log must be closed properly on Ctrl-C"
    poses = run.robot("elisa1", "pose_true")
    assert len(poses.t) > 100 and poses.t[-1] > 1.0
    wheels = run.robot("elisa1", "wheels")
    assert wheels["left"][-1] == 0.0 and wheels["right"][-1] == 0.0, "robots are stopped at the end"
