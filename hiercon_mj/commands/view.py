"""``hiercon view RUN_DIR``: replay a recorded run in meshcat (time slider), or export it as one HTML file.

    hiercon view runs/demo-...            serve the replay on http://127.0.0.1:PORT/static/ until Ctrl-C
    hiercon view runs/demo-... --open     ... and open it in the default browser
    hiercon view runs/demo-... --html out.html    write a self-contained page and exit

The replay is built from the run log alone (see :mod:`hiercon_mj.viz.replay`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hiercon_mj.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="replay a recorded run in meshcat (or export it as HTML)")
    p.add_argument("run_dir", help="a run directory (holding log.mcap)")
    p.add_argument("--html", metavar="FILE", help="write the replay as one self-contained HTML file and exit")
    p.add_argument("--fps", type=float, default=30.0, help="animation frames per second of run time (default 30)")
    p.add_argument("--source", choices=("auto", "true", "observed", "estimate"), default="auto",
                   help="robot poses to show (default: true pose if logged, else observed, else estimate)")
    p.add_argument("--open", action="store_true", help="open the viewer page in the default browser")
    p.add_argument("--serve-for", type=float, default=None, metavar="S",
                   help="stop serving after S seconds (default: until Ctrl-C)")
    p.set_defaults(func=_main)


def output_file(path: str, *, option: str) -> Path:
    """``path`` for a file a command writes: its folder is created if missing.

    Raises:
        ConfigError: ``path`` is a directory, or its folder cannot be created (a file is in the way, no
            permission); the message names ``option`` and the path.
    """
    out = Path(path)
    if out.is_dir():
        raise ConfigError(f"{option} {path!r} is a directory; give a file name")
    blocker = next((p for p in out.parents if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        raise ConfigError(f"{option} {path!r}: cannot create its folder: {str(blocker)!r} is a file")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path!r}: cannot create its folder {str(out.parent)!r}: "
                          f"{exc.strerror or exc}") from None
    return out


def _main(args: argparse.Namespace) -> int:
    from hiercon_mj.runtime.rundir import require_complete
    from hiercon_mj.viz.replay import Replay, export_html

    require_complete(args.run_dir, what="hiercon view")
    try:
        if args.html:
            path = export_html(args.run_dir, output_file(args.html, option="--html"), fps=args.fps,
                               source=args.source)
            print(f"wrote {path}")
            return 0
        with Replay(args.run_dir, fps=args.fps, source=args.source) as rep:
            tl = rep.timeline
            print(f"replaying {args.run_dir}: {len(tl.robots)} robot(s), {tl.duration:.2f} s, {len(tl.times)} frames "
                  f"({tl.source} poses)")
            print(f"open {rep.url}  (Open Controls > Animations: play / time slider); Ctrl-C to stop", flush=True)
            if args.open:
                rep.vis.open()
            deadline = time.monotonic() + args.serve_for if args.serve_for is not None else None
            try:
                while deadline is None or time.monotonic() < deadline:
                    time.sleep(0.2)
                    if not rep.server.running():
                        print("hiercon view: the meshcat server stopped", file=sys.stderr)
                        return 1
            except KeyboardInterrupt:  # the normal way to stop serving
                print("hiercon view: stopped", file=sys.stderr)
        return 0
    except (ValueError, FileNotFoundError) as exc:
        raise ConfigError(str(exc)) from exc
