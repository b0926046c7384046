"""Offscreen rendering, headless (MUJOCO_GL=egl or osmesa). Skipped with the reason where no GL exists."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # must precede the first GL context; CI sets it too

import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.planning.workspace import grid_workspace

pytestmark = pytest.mark.gl


def _frame(drv: MujocoDriver, **kw: object) -> np.ndarray:
    try:
        return drv.render(160, 120, **kw)
    except Exception as exc:  # no GL context on this machine: say which backend failed and why
        if "gl" in type(exc).__module__.lower() or "GL" in str(exc) or "EGL" in str(exc) or "context" in str(exc):
            pytest.skip(f"no OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}; it must be set before "
                        f"mujoco is first imported, e.g. MUJOCO_GL=egl pytest): {exc}")
        raise


@pytest.mark.slow
def test_offscreen_frame_shows_cells_and_moving_robots() -> None:
    ws = grid_workspace(2, 3, labels={"c11": "b", "c23": "g"})
    drv = MujocoDriver(ws, ["r1", "r2"])
    drv.reset(poses={"r1": (0.1, 0.1, 0.0), "r2": (0.6, 0.4, 0.0)}, seed=0)
    img = _frame(drv)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert img.std() > 10  # not a blank frame: coloured cells on a grey floor
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    drv.command({"r1": WheelSpeeds(0.3, 0.3)})
    drv.wait_until(1.0)
    moved = _frame(drv)
    assert np.abs(moved.astype(int) - img.astype(int)).sum() > 0  # the robot moved in the picture
    persp = _frame(drv, camera="perspective")
    assert persp.shape == (120, 160, 3) and not np.array_equal(persp, moved)
    with pytest.raises(ValueError, match="unknown camera 'nope'"):
        drv.render(32, 32, camera="nope")
    drv.close()
