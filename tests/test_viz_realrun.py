"""The viewers on a real (short) run of the hierarchy: thesis_ch7 on the ideal driver, 3 s of driver time."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import meshcat
import numpy as np
import pytest

from hiercon_mj.experiment import load_experiment
from hiercon_mj.runtime.hierarchy import Hierarchy
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter, read_run
from hiercon_mj.runtime.runner import with_run_options
from hiercon_mj.runtime.setup import build_components, make_driver
from hiercon_mj.viz.live import LiveView, LogTee
from hiercon_mj.viz.replay import build_animation, draw_replay
from hiercon_mj.viz.scene import ROOT
from hiercon_mj.viz.server import decode_static_html
from hiercon_mj.viz.synthetic import RecordingWindow
from hiercon_mj.viz.timeline import load_timeline

EXPERIMENT = Path(__file__).resolve().parents[1] / "experiments" / "thesis_ch7.toml"


@pytest.fixture(scope="module")
def viewed_run(tmp_path_factory):
    """A real run whose log is teed into a live view (the ``--view`` wiring of the live module's docstring)."""
    exp = with_run_options(load_experiment(EXPERIMENT), driver="ideal", duration=3.0)
    exp = exp.replace(run=dataclasses.replace(exp.run, status_period=0.0))
    comps = build_components(exp, base_dir=EXPERIMENT.parent)
    rd = RunDirectory(tmp_path_factory.mktemp("real") / "run").create()
    driver = make_driver(exp, comps.workspace, "ideal")
    view = LiveView(comps.workspace, [r.name for r in exp.robots], out=None)
    log = LogTee(RunLogWriter(rd.log), view)
    try:
        outcome = Hierarchy(exp, comps, driver, log=log).run()
    finally:
        log.close()
        driver.close()
    assert view.flush(timeout=10)
    yield rd.root, view, outcome
    view.close()


@pytest.mark.slow
def test_live_view_ends_on_the_last_logged_pose(viewed_run):
    root, view, _ = viewed_run
    log = read_run(root)
    last = log.robot("elisa1", "pose_true").messages[-1]
    cmds = decode_static_html(view.vis.static_html())
    tf = [c for c in cmds if c.get("type") == "set_transform" and c.get("path") == f"/meshcat/{ROOT}/robots/elisa1"]
    data = getattr(tf[-1]["matrix"], "data", tf[-1]["matrix"])
    M = (np.frombuffer(data, dtype=np.float32) if isinstance(data, bytes) else np.asarray(data)).reshape(4, 4).T
    np.testing.assert_allclose(M[:2, 3], [last["x"], last["y"]], atol=1e-6)
    plan = log.topic("/plan").messages[0]["robots"]["elisa1"]
    segments = {c["path"] for c in cmds if c.get("type") == "set_object"
                and c.get("path", "").startswith(f"/meshcat/{ROOT}/plan/elisa1/")}
    path = plan["prefix"] + plan["suffix"] + plan["suffix"][:1]
    assert len(segments) == sum(a != b for a, b in itertools.pairwise(path))
    assert any(c.get("path") == f"/meshcat/{ROOT}/mpc/elisa1/line" for c in cmds)
    assert view.stats.draws >= 1 and view.enabled


@pytest.mark.slow
def test_replay_of_the_real_run_matches_its_log(viewed_run):
    root, _, _ = viewed_run
    log = read_run(root)
    truth = log.robot("elisa1", "pose_true")
    tl = load_timeline(log, fps=20.0)
    assert tl.source == "true" and tl.duration == pytest.approx(float(truth.t[-1] - truth.t[0]))
    clip = build_animation(draw_replay(meshcat.Visualizer(window=RecordingWindow()), tl), tl).clips
    pos = next(c for p, c in clip.items() if p.lower() == f"/meshcat/{ROOT}/robots/elisa1").tracks["position"]
    # frame times that are log sample times reproduce the samples exactly
    for k, t in enumerate(tl.times):
        j = np.flatnonzero(np.isclose(truth.t, t, atol=1e-9))
        if len(j):
            np.testing.assert_allclose(pos.values[k][:2], [truth["x"][j[0]], truth["y"][j[0]]], atol=1e-12)
    assert len(tl.tracks["elisa1"].mpc_t) == sum(bool(m["success"]) for m in log.robot("elisa1", "mpc").messages)


@pytest.mark.gl
@pytest.mark.slow
def test_video_of_the_real_run(viewed_run, tmp_path):
    from hiercon_mj.viz.video import render_video

    root, _, _ = viewed_run
    res = render_video(root, tmp_path / "real.gif", fps=1.0, width=96, height=54)
    assert res.frames == 4 and res.path.is_file()  # 3 s of run at 1 fps: t = 0, 1, 2, 3


@pytest.mark.slow
def test_hiercon_run_with_view(tmp_path, capsys):
    """``hiercon run --view`` (the runtime's wiring of LiveView/LogTee): the run completes, prints the URL."""
    from hiercon_mj.cli import main as cli_main

    out = tmp_path / "run"
    code = cli_main(["run", str(EXPERIMENT), "--driver", "ideal", "--duration", "2", "--out", str(out),
                     "--no-figures", "--quiet", "--view"])
    assert code in (0, 3)  # 3: ran, specification not (yet) satisfied in 2 s
    assert "live view: http://127.0.0.1:" in capsys.readouterr().err
    assert len(read_run(out).robot("elisa1", "pose_true")) > 0
