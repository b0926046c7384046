"""Test-wide setup: headless GL for MuJoCo's offscreen renderer, and a private set cache per session."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when it first creates a context; EGL works headless on the CI machines
# (OSMesa via Debian's libosmesa6 is the fallback a user can select with MUJOCO_GL=osmesa).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
