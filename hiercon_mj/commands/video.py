"""``hiercon video RUN_DIR [--out FILE] [--fps N]``: render a recorded run offscreen with MuJoCo to MP4 / GIF.

Headless: rendering uses EGL. MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is first imported, so
when the variable is unset this command re-runs itself in a child process with ``MUJOCO_GL=egl`` (and
``PYOPENGL_PLATFORM=egl``); set ``MUJOCO_GL=osmesa`` yourself for software rendering.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from collections.abc import Sequence

from hiercon_mj.errors import ConfigError, HierconError


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="a run directory (holding log.mcap)")
    p.add_argument("--out", metavar="FILE", default=None, help="output .mp4 or .gif (default RUN_DIR/video.mp4)")
    p.add_argument("--fps", type=float, default=30.0, help="video frames per second (default 30)")
    p.add_argument("--size", default="960x540", metavar="WxH", help="frame size in pixels (default 960x540)")
    p.add_argument("--speed", type=float, default=1.0, help="run seconds per video second (default 1)")
    p.add_argument("--source", choices=("auto", "true", "observed", "estimate"), default="auto",
                   help="robot poses to show (default: true pose if logged, else observed, else estimate)")
    p.add_argument("--camera", choices=("overview", "perspective"), default="overview",
                   help="arena camera (default overview: top-down)")
    p.add_argument("--shadows", action="store_true", help="render shadows (slower in software GL)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("video", help="render a recorded run offscreen (MuJoCo, EGL) to MP4 or GIF")
    _add_arguments(p)
    p.set_defaults(func=_main)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT in pixels (e.g. 960x540), got {text!r}") from None
    return w, h


def _render(args: argparse.Namespace) -> int:
    from hiercon_mj.commands.progress import bars_enabled
    from hiercon_mj.commands.view import output_file
    from hiercon_mj.runtime.rundir import require_complete
    from hiercon_mj.viz.video import render_video

    require_complete(args.run_dir, what="hiercon video")
    w, h = _size(args.size)
    out = output_file(args.out, option="--out") if args.out else None
    bar = None
    if bars_enabled():
        from tqdm import tqdm

        bar = tqdm(desc="video", unit="frame", dynamic_ncols=True, leave=False)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    try:
        res = render_video(args.run_dir, out, fps=args.fps, width=w, height=h, source=args.source,
                           camera=args.camera, speed=args.speed, shadows=args.shadows, progress=progress)
    except (ValueError, FileNotFoundError) as exc:
        raise ConfigError(str(exc)) from exc
    finally:
        if bar is not None:
            bar.close()
    if res.note:
        print(f"hiercon video: {res.note}", file=sys.stderr)
    print(f"wrote {res.path} ({res.format}, {res.frames} frames at {res.fps:g} fps, {res.width}x{res.height}, "
          f"{res.wall_s:.1f} s)")
    return 0


def _main(args: argparse.Namespace) -> int:
    from hiercon_mj.runtime.rundir import require_complete

    require_complete(args.run_dir, what="hiercon video")  # before a child process is started
    if os.environ.get("MUJOCO_GL"):
        return _render(args)
    env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "egl"))
    argv = [args.run_dir, "--fps", repr(args.fps), "--size", args.size, "--speed", repr(args.speed),
            "--source", args.source, "--camera", args.camera, *(["--shadows"] if args.shadows else [])]
    if args.out:
        argv += ["--out", args.out]
    return subprocess.call([sys.executable, "-m", "hiercon_mj.commands.video", *argv], env=env)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hiercon_mj.commands.video ARGS`` (the child process of :func:`_main`)."""
    p = argparse.ArgumentParser(prog="hiercon video")
    _add_arguments(p)
    args = p.parse_args(argv)
    from hiercon_mj.commands.exitcodes import ExitCode, for_exception

    try:
        return _render(args)
    except HierconError as exc:
        print(f"hiercon video: error: {exc}", file=sys.stderr)
        return for_exception(exc)
    except KeyboardInterrupt:
        print("hiercon video: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
