"""Offscreen MuJoCo video of a run: robots where the log puts them (pinhole projection oracle), MP4/GIF files,
the ffmpeg-less fallback and ``hiercon video``."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from hiercon_mj.cli import main as cli_main
from hiercon_mj.viz import video as video_mod
from hiercon_mj.viz.synthetic import write_synthetic_run
from hiercon_mj.viz.timeline import load_timeline
from hiercon_mj.viz.video import FrameRenderer, render_video

pytestmark = pytest.mark.gl
W, H = 480, 270


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("video") / "run", duration=2.0)


@pytest.fixture(scope="module")
def frames(run_dir):
    tl = load_timeline(run_dir, fps=2.0)  # frames at t = 0, 0.5, 1.0, 1.5, 2.0
    try:
        with FrameRenderer(tl, width=W, height=H, overlays=False) as plain, \
                FrameRenderer(tl, width=W, height=H) as over:
            yield tl, plain, [plain.render(k) for k in range(len(tl.times))], [over.render(k) for k in (0,)]
    except Exception as exc:  # no GL context on this machine
        if "gl" in str(exc).lower() or "egl" in str(exc).lower():
            pytest.skip(f"no OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}")
        raise


def project(fr: FrameRenderer, x: float, y: float, z: float) -> tuple[int, int]:
    """Pixel (row, col) of a world point in the top-down ``overview`` camera (pinhole, MuJoCo's vertical fovy)."""
    import mujoco

    cam = mujoco.mj_name2id(fr.model, mujoco.mjtObj.mjOBJ_CAMERA, "overview")
    cx, cy, cz = fr.data.cam_xpos[cam]
    f = (H / 2) / math.tan(math.radians(fr.model.cam_fovy[cam]) / 2)
    col = W / 2 + f * (x - cx) / (cz - z)
    row = H / 2 - f * (y - cy) / (cz - z)
    return int(round(row)), int(round(col))


def plate(px, robot_index: int) -> bool:
    """The pixel shows robot ``robot_index``'s top plate: the arena paints it in palette.robot_colour(index)
    (elisa2: purple #7b3294). Lighting scales the colour, so the test is on its direction in RGB: the
    pixel's deviation from grey points the way the colour's does (cosine > 0.95) and is saturated."""
    from hiercon_mj import palette

    want = np.array(palette.rgb8(palette.robot_colour(robot_index)), float)
    got = np.array([int(v) for v in px], float)
    dw, dg = want - want.mean(), got - got.mean()
    return bool(np.linalg.norm(dg) > 40 and dw @ dg / (np.linalg.norm(dw) * np.linalg.norm(dg)) > 0.95)


def test_frames_show_the_robot_where_the_log_puts_it(frames):
    tl, fr, imgs, _ = frames
    top = 0.0325  # the Elisa-3's top plate height [m] (models/elisa3.xml `top`)
    x1, y1, _ = tl.tracks["elisa2"].poses[2]  # t = 1 s: halfway from c12 to c13, on the cell border
    np.testing.assert_allclose([x1, y1], [0.5, 0.125], atol=1e-12)
    mid = project(fr, x1, y1, top)
    start = project(fr, 0.375, 0.125, top)  # elisa2's start, c12's centre
    assert plate(imgs[2][mid], 1) and not plate(imgs[0][mid], 1)
    assert plate(imgs[0][start], 1) and not plate(imgs[2][start], 1)
    assert imgs[0].shape == (H, W, 3) and imgs[0].dtype == np.uint8


def test_overlays_draw_the_mpc_prediction(frames):
    tl, fr, imgs, over = frames
    bead = tl.tracks["elisa1"].mpc_at(0.0)[2]  # elisa1's prediction for t = 1 s, away from the robot
    rc = project(fr, float(bead[0]), float(bead[1]), 0.003)
    r, g, b = (int(v) for v in over[0][rc])
    assert r > g + 60 and r > b + 30  # elisa1's overlay colour (palette.ROBOT_COLOURS[0], orange)
    r0, g0, b0 = (int(v) for v in imgs[0][rc])
    assert not (r0 > g0 + 60 and r0 > b0 + 30)


def test_annotations_time_legend_and_cell_names(run_dir):
    """The time, the palette legend (label and robot swatches) and the cell names are drawn on the frame;
    without annotations the same frame has none of them."""
    from hiercon_mj import palette

    tl = load_timeline(run_dir, fps=2.0)
    try:
        with FrameRenderer(tl, width=W, height=H, overlays=False, annotations=True) as ann, \
                FrameRenderer(tl, width=W, height=H, overlays=False) as plain:
            a0, a1, p0 = ann.render(0), ann.render(1), plain.render(0)
            corner = ann.project(float(tl.workspace.cells[0].vertices[:, 0].min()) + 0.01,
                                 float(tl.workspace.cells[0].vertices[:, 1].max()) - 0.01, 0.001)
    except Exception as exc:  # no GL context on this machine
        if "gl" in str(exc).lower():
            pytest.skip(f"no OpenGL context: {exc}")
        raise

    def count(img, colour):
        return int(np.all(img == np.array(palette.rgb8(colour), dtype=np.uint8), axis=2).sum())

    swatch = max(8, round(H / 36)) ** 2 // 2
    labels = sorted(tl.workspace.labels)
    for i, r in enumerate(tl.robots):
        assert count(a0, palette.robot_colour(i)) >= swatch and count(p0, palette.robot_colour(i)) == 0, r
    for lab in labels:
        assert count(a0, palette.label_colours(labels)[lab]) >= swatch, lab
    # the time box (top left) changes from t = 0 to t = 0.5 s; the plain frames there are the same scene
    box = (slice(0, H // 10), slice(0, W // 6))
    assert np.any(a0[box] != a1[box]) and np.any(a0[box] != p0[box])
    # the first cell's name sits at its upper-left corner: dark text pixels there, none in the plain frame
    u, v = int(corner[0]), int(corner[1])
    patch = (slice(v, v + 8), slice(u, u + 12))
    assert (a0[patch].max(axis=2) < 90).any() and not (p0[patch].max(axis=2) < 90).any()


def test_mp4_and_gif_files(run_dir, tmp_path):
    res = render_video(run_dir, tmp_path / "v.mp4", fps=5, width=161, height=91)
    assert res.format == "mp4" and res.frames == 11 and (res.width, res.height) == (160, 90)
    import imageio_ffmpeg  # ships the ffmpeg that wrote it: no system ffmpeg needed

    assert imageio_ffmpeg.count_frames_and_secs(str(res.path))[0] == 11
    reader = imageio_ffmpeg.read_frames(str(res.path))
    assert next(reader)["size"] == (160, 90)
    reader.close()
    if shutil.which("ffprobe"):
        out = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                              "stream=nb_read_frames,width,height", "-of", "csv=p=0", str(res.path)],
                             capture_output=True, text=True, check=True).stdout.strip()
        assert out == "160,90,11"
    calls = []
    gif = render_video(run_dir, tmp_path / "v.gif", fps=4, width=120, height=68, speed=2.0,
                       progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k, 5) for k in range(1, 6)]  # the video command's progress bar
    with Image.open(gif.path) as im:
        assert im.n_frames == gif.frames == 5  # 2 s of run at 2x speed, 4 fps: frames at 0, 0.5, ... 2 s
        assert im.size == (120, 68)


def test_gif_fallback_without_ffmpeg(run_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(video_mod, "ffmpeg_executable", lambda: None)
    res = render_video(run_dir, tmp_path / "v.mp4", fps=2, width=96, height=54)
    assert res.format == "gif" and res.path.suffix == ".gif" and "ffmpeg" in res.note
    assert not (tmp_path / "v.mp4").exists()
    with Image.open(res.path) as im:
        assert im.n_frames == 5


def test_bad_arguments(run_dir, tmp_path):
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        render_video(run_dir, tmp_path / "v.avi")
    with pytest.raises(ValueError, match="frame size"):
        render_video(run_dir, tmp_path / "v.mp4", width=4000)
    with pytest.raises(ValueError, match="speed"):
        render_video(run_dir, tmp_path / "v.mp4", speed=0)


def test_video_command(run_dir, tmp_path, capsys):
    out = tmp_path / "c.gif"
    assert cli_main(["video", str(run_dir), "--out", str(out), "--fps", "2", "--size", "96x54"]) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out
    assert cli_main(["video", str(run_dir), "--size", "big"]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err


def test_video_command_sets_up_egl_itself(run_dir, tmp_path):
    """Without MUJOCO_GL the command re-runs itself with MUJOCO_GL=egl (MuJoCo reads it at import)."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = tmp_path / "s.gif"
    res = subprocess.run([sys.executable, "-m", "hiercon_mj.cli", "video", str(run_dir), "--out", str(out),
                          "--fps", "1", "--size", "64x36"], env=env, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert out.is_file()
