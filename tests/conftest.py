"""Test-wide setup: headless GL for MuJoCo's offscreen renderer, Ctrl-C as in a terminal, and a private set
cache per session.

The set cache (:func:`hiercon_mj.sets.default_cache_dir`: ``$HIERCON_CACHE``, else ``~/.cache/hiercon_mj``)
is pointed at a fresh temporary folder for the session, removed at its end, so no test reads or writes the
user's cache (and a stale or corrupt user cache cannot change a verdict). Processes the tests start (CLI
subprocesses, ``pytest-xdist`` workers) inherit it: the workers of one ``-n`` session share one cache. To
reuse a warm folder on purpose, set ``HIERCON_TEST_CACHE`` to it (it is used as is and never removed).
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import signal
import tempfile

import pytest

# A private set cache for this session (module level: before any test module imports the package). An
# xdist worker keeps the folder its controller made (it inherits the variable; the controller removes it).
if "PYTEST_XDIST_WORKER" not in os.environ:
    _own = os.environ.get("HIERCON_TEST_CACHE")
    if _own:
        os.environ["HIERCON_CACHE"] = _own
    else:
        _private = tempfile.mkdtemp(prefix="hiercon-test-cache-")
        os.environ["HIERCON_CACHE"] = _private
        atexit.register(shutil.rmtree, _private, ignore_errors=True)

# A background job of a non-interactive shell (`cmd &` in a script, some CI runners) starts with SIGINT
# ignored, and children inherit that: the tests of Ctrl-C (held back at the end of a run, a real SIGINT to
# `hiercon run`) would then test nothing or fail. Give the session Python's own handler, as a terminal
# does; processes the tests start get the default disposition back at exec.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# MuJoCo picks its GL backend when it first creates a context; EGL works headless on the CI machines
# (OSMesa via Debian's libosmesa6 is the fallback a user can select with MUJOCO_GL=osmesa).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


@functools.cache
def gl_unavailable() -> str | None:
    """Why no OpenGL context can be made here (None: it can): MuJoCo's offscreen renderer on a tiny model."""
    try:
        import mujoco

        renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16)
        renderer.close()
    except Exception as exc:
        return (f"no OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}; install libegl1, or libosmesa6 with "
                f"MUJOCO_GL=osmesa): {type(exc).__name__}: {str(exc)[:200]}")
    return None


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``gl`` are skipped, with the reason, where no OpenGL context exists."""
    if item.get_closest_marker("gl") is not None:
        reason = gl_unavailable()
        if reason is not None:
            pytest.skip(reason)
