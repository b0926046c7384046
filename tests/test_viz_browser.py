"""The viewer page in a real browser: headless Chromium (Debian's ``chromium``) loads the meshcat page
served on 127.0.0.1 and takes screenshots; the arena must be there, and the replay animation must end
where the log ends."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import meshcat
import numpy as np
import pytest
from PIL import Image

from hiercon_mj.viz.replay import draw_replay
from hiercon_mj.viz.server import MeshcatServer
from hiercon_mj.viz.synthetic import write_synthetic_run
from hiercon_mj.viz.timeline import load_timeline

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium)"),
]
SIZE = (800, 600)


def screenshot(url: str, out: Path, *, budget_ms: int = 6000) -> np.ndarray:
    """``(H, W, 3)`` uint8 screenshot of ``url`` by headless Chromium (software WebGL)."""
    with tempfile.TemporaryDirectory() as profile:
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--use-angle=swiftshader", "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
               f"--screenshot={out}", f"--window-size={SIZE[0]},{SIZE[1]}", f"--virtual-time-budget={budget_ms}",
               url]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.is_file(), f"chromium wrote no screenshot (exit {res.returncode}): {res.stderr[-1000:]}"
    return np.asarray(Image.open(out).convert("RGB"))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("browser") / "run", duration=2.0)


def _shot_of(timeline, out: Path, *, play: bool = False, draw: bool = True) -> np.ndarray:
    with MeshcatServer() as server:
        win = server.window(timeout_ms=30000)
        vis = meshcat.Visualizer(window=win)
        if draw:
            with win.batch():
                draw_replay(vis, timeline, play=play)
        else:  # meshcat's page as our scenes leave it (no grid, no axes), with nothing drawn
            vis["/Grid"].set_property("visible", False)
            vis["/Axes"].set_property("visible", False)
        img = screenshot(server.web_url, out)
        win.close()
    return img


def _label_a(img: np.ndarray) -> np.ndarray:
    """Pixels near the label-a cell's colour of the one palette (yellow #eeca3b for the synthetic run's
    labels a, b): neither the sky-blue background nor a robot or the b cell (blue) is near it."""
    from hiercon_mj import palette

    want = np.array(palette.rgb8(palette.label_colour("a", ["a", "b"])), dtype=int)
    return np.all(np.abs(img.astype(int) - want) < 40, axis=-1)


@pytest.mark.slow
def test_page_shows_the_arena(run_dir, tmp_path):
    tl = load_timeline(run_dir, fps=10.0)
    empty = _shot_of(tl, tmp_path / "empty.png", draw=False)
    scene = _shot_of(tl, tmp_path / "scene.png")
    assert scene.shape == empty.shape == (SIZE[1], SIZE[0], 3)
    h, w = scene.shape[:2]
    centre = (slice(h // 3, 2 * h // 3), slice(w // 3, 2 * w // 3))
    diff = np.abs(scene.astype(int) - empty.astype(int)).sum(axis=2)
    # the arena fills the centre of the view: most centre pixels are not the background there
    assert (diff[centre] > 60).mean() > 0.8
    # the background around it is untouched (top band, above the arena)
    assert (diff[: h // 10] > 30).mean() < 0.05
    # the label colours reach the page: the a cell (c11) is drawn in its palette colour, the empty page has none
    assert _label_a(scene).sum() > 2000 and _label_a(empty).sum() == 0


@pytest.mark.slow
def test_replay_animation_ends_at_the_logs_last_poses(run_dir, tmp_path):
    """Played to its end (virtual time > 2 s run), the animated page equals a still scene of the last frame."""
    tl = load_timeline(run_dir, fps=10.0)
    end = float(tl.times[-1])
    played = _shot_of(tl, tmp_path / "played.png", play=True)
    final = _shot_of(load_timeline(run_dir, fps=10.0, t_start=end, t_end=end), tmp_path / "final.png")
    start = _shot_of(tl, tmp_path / "start.png")
    d_final = np.abs(played.astype(int) - final.astype(int)).sum(axis=2)
    d_start = np.abs(played.astype(int) - start.astype(int)).sum(axis=2)
    moved = d_start > 60  # where the robots were at t = 0 and are at the end
    assert moved.sum() > 200, "the animation did not move the robots"
    assert (d_final > 60).sum() < 0.1 * moved.sum()
