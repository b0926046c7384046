"""The ``hiercon`` command: one CLI, one subcommand per module under :mod:`hiercon_mj.commands`.

Each command module defines ``register(subparsers) -> None``, which adds its parser and sets
``func=handler`` where ``handler(args) -> int`` returns the exit status. Command modules are imported
lazily by name so that a missing optional dependency of one command never breaks the others.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from hiercon_mj import __version__
from hiercon_mj.errors import HierconError

#: Subcommand modules, in help order (``hiercon_mj.commands.<name>``).
COMMANDS: tuple[str, ...] = (
    "demo",
    "plan",
    "run",
    "bench",
    "sweep",
    "tune",
    "calibrate",
    "compare",
    "view",
    "video",
    "lab",
)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="hiercon", description="Contract-based hierarchical control of Elisa-3 teams, physics in the loop."
    )
    parser.add_argument("--version", action="version", version=f"hiercon_mj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"hiercon_mj.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hiercon_mj.commands.{name}":
                continue  # not built yet
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hiercon`` console script; returns the process exit status."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        # Headless: MuJoCo/dm_control would otherwise probe GLFW (and warn) before falling back.
        os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except HierconError as exc:
        print(f"hiercon {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"hiercon {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
