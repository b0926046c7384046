"""Replay animation built from the log alone: keys equal the log's poses; HTML export; ``hiercon view``."""

from __future__ import annotations

import itertools
import math

import meshcat
import numpy as np
import pytest

from hiercon_mj.cli import main as cli_main
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter
from hiercon_mj.viz.replay import HIDDEN_SCALE, build_animation, draw_replay, export_html
from hiercon_mj.viz.scene import ROOT
from hiercon_mj.viz.server import decode_static_html
from hiercon_mj.viz.synthetic import RecordingWindow, synthetic_path, write_synthetic_run
from hiercon_mj.viz.timeline import load_timeline

WS = grid_workspace(2, 3, labels={"c11": "a", "c23": "b"})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("replay") / "run", duration=2.0)


def _clips(anim):
    return {path.lower(): clip for path, clip in anim.clips.items()}


def test_robot_keys_are_the_logged_poses(run_dir):
    tl = load_timeline(run_dir, fps=10.0)
    vis = meshcat.Visualizer(window=RecordingWindow())
    scene = draw_replay(vis, tl)
    clips = _clips(build_animation(scene, tl))
    clip = clips[f"/meshcat/{ROOT}/robots/elisa1"]
    assert clip.fps == 10.0
    pos, quat = clip.tracks["position"], clip.tracks["quaternion"]
    assert pos.frames == [float(k) for k in range(len(tl.times))]  # frame k is t = k / fps
    for k, t in enumerate(tl.times):
        x, y, th = synthetic_path(WS, ["c11", "c12"], t, duration=2.0)
        np.testing.assert_allclose(pos.values[k], [x, y, 0.0], atol=1e-9)
        np.testing.assert_allclose(quat.values[k], [0, 0, math.sin(th / 2), math.cos(th / 2)], atol=1e-12)


def test_mpc_beads_step_at_each_solve(run_dir):
    tl = load_timeline(run_dir, fps=10.0)
    vis = meshcat.Visualizer(window=RecordingWindow())
    clips = _clips(build_animation(draw_replay(vis, tl), tl))
    bead = clips[f"/meshcat/{ROOT}/mpc/elisa2/p3"].tracks["position"]
    tr = tl.tracks["elisa2"]
    for tj, pts in zip(tr.mpc_t, tr.mpc_points, strict=True):
        f = tj * 10.0
        k = bead.frames.index(f)
        np.testing.assert_allclose(bead.values[k][:2], pts[3], atol=1e-12)
        if k > 0:  # just before a solve the previous prediction still holds
            assert bead.frames[k - 1] == pytest.approx(f - 1e-3)
            np.testing.assert_allclose(bead.values[k - 1], bead.values[k - 2], atol=1e-12)
    assert all(b > a for a, b in itertools.pairwise(bead.frames))


def test_replans_switch_plan_drawings(tmp_path):
    rd = RunDirectory(tmp_path / "r").create()
    with RunLogWriter(rd.log) as log:
        log.write("/run/info", 0.0, {"robots": ["r1"], "cells": [
            {"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in WS.cells]})
        for t in (0.0, 1.0):
            log.write_robot("r1", "pose_true", t, {"x": 0.1 + 0.1 * t, "y": 0.1, "theta": 0.0})
        log.write("/plan", 0.0, {"success": True, "robots": {"r1": {"prefix": ["c11"], "suffix": ["c12"]}}})
        log.write("/plan", 0.5, {"success": True, "robots": {"r1": {"prefix": ["c11"], "suffix": ["c21"]}}})
    tl = load_timeline(rd.root, fps=10.0)
    vis = meshcat.Visualizer(window=RecordingWindow())
    clips = _clips(build_animation(draw_replay(vis, tl), tl))
    first = clips[f"/meshcat/{ROOT}/plans/p0"].tracks["scale"]
    second = clips[f"/meshcat/{ROOT}/plans/p1"].tracks["scale"]

    def at(track, frame):
        k = max(i for i, f in enumerate(track.frames) if f <= frame)
        return track.values[k][0]

    assert at(first, 2.0) == 1.0 and at(first, 6.0) == HIDDEN_SCALE
    assert at(second, 2.0) == HIDDEN_SCALE and at(second, 6.0) == 1.0


def test_static_html_export_holds_scene_and_animation(run_dir, tmp_path):
    out = export_html(run_dir, tmp_path / "replay.html", fps=10.0)
    html = out.read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html
    cmds = decode_static_html(html)
    anims = [c for c in cmds if c.get("type") == "set_animation"]
    assert len(anims) == 1
    paths = {a["path"] for a in anims[0]["animations"]}
    assert f"/meshcat/{ROOT}/robots/elisa1" in paths and f"/meshcat/{ROOT}/robots/elisa2" in paths
    assert any(c.get("path") == f"/meshcat/{ROOT}/arena/cells/c23" for c in cmds if c.get("type") == "set_object")


def test_view_command_html_and_errors(run_dir, tmp_path, capsys):
    out = tmp_path / "v.html"
    assert cli_main(["view", str(run_dir), "--html", str(out), "--fps", "5"]) == 0
    assert out.stat().st_size > 100_000 and "wrote" in capsys.readouterr().out
    assert cli_main(["view", str(run_dir), "--serve-for", "0.2"]) == 0
    assert "127.0.0.1" in capsys.readouterr().out
    assert cli_main(["view", str(tmp_path / "missing")]) == 2
    assert "no run directory" in capsys.readouterr().err


def test_html_export_has_a_legend_and_the_cell_names(run_dir, tmp_path):
    """Issue 28 item 5: the HTML export had no legend and no cell names."""
    from hiercon_mj import palette

    html = export_html(run_dir, tmp_path / "replay.html", fps=5.0).read_text(encoding="utf-8")
    tl = load_timeline(run_dir, fps=5.0)
    legend = html[html.index('<div id="hiercon-legend"'):html.rindex("</body>")]
    for i, robot in enumerate(tl.robots):
        assert robot in legend and palette.robot_colour(i) in legend
    for lab in tl.workspace.labels:
        assert f"{palette.label_text(lab)} cell" in legend and palette.label_colour(lab, tl.workspace.labels) in legend
    names = {c["path"].rsplit("/", 1)[-1] for c in decode_static_html(html) if c.get("type") == "set_object"
             and c["path"].startswith(f"/meshcat/{ROOT}/arena/names/")}
    assert names == {c.name for c in tl.workspace.cells}


def test_text_mesh_glyphs_are_where_and_as_tall_as_asked():
    """Independent of the triangulation: an "E"'s box is the cap height tall (DejaVu Sans Bold's capitals,
    0.729 em, are what `height` asks for), its top-left at (x, y); an "O" leaves its middle uncovered."""
    from matplotlib.path import Path as MplPath

    from hiercon_mj.viz.scene import text_mesh

    v, f = text_mesh("E", x=0.3, y=0.2, height=0.01)
    assert v[:, 1].max() == pytest.approx(0.2, abs=1e-9) and v[:, 1].min() == pytest.approx(0.19, rel=0.03)
    assert 0.3 <= v[:, 0].min() < 0.3 + 0.002 and np.all(v[:, 2] > 0)
    v, f = text_mesh("O", x=0.0, y=0.0, height=0.01)
    mid = (v[:, :2].min(axis=0) + v[:, :2].max(axis=0)) / 2
    inside = [MplPath(v[tri, :2]).contains_point(mid) for tri in f]
    assert not any(inside), "the hole of the O is not filled"
    probe = np.array([v[:, 0].min() + 0.0004, mid[1]])  # on the O's left stroke
    assert any(MplPath(v[tri, :2]).contains_point(probe) for tri in f)
    assert text_mesh("  ", x=0.0, y=0.0, height=0.01)[1].shape == (0, 3)
