"""The ``hiercon`` command: one CLI, one subcommand per module under :mod:`hiercon_mj.commands`.

Each command module defines ``register(subparsers) -> None``, which adds its parser and sets
``func=handler`` where ``handler(args) -> int`` returns the exit status (:mod:`hiercon_mj.commands.exitcodes`).
Only the module of the command being run is imported: the others appear in ``hiercon --help`` through their
one-line help in :data:`COMMANDS`, so ``hiercon --help`` costs no more than Python's start-up plus argparse,
and a missing optional dependency of one command never breaks the others.

The entry point :func:`main` handles, for every command: Ctrl-C at any moment (exit 130, one line, no
traceback), a closed output pipe (``hiercon plan FILE --json | head``: exit 141, no traceback), and errors
of the package (one ``hiercon CMD: error: ...`` line; exit 2 for bad input, 1 otherwise).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Iterable, Sequence

from hiercon_mj import __version__
from hiercon_mj.commands.exitcodes import EPILOG, ExitCode, add_exit_codes, for_exception
from hiercon_mj.errors import HierconError

#: Subcommand modules (``hiercon_mj.commands.<name>``) in help order, with their one-line help (the
#: same text the module's own ``register`` gives; a test keeps the two equal).
COMMANDS: dict[str, str] = {
    "demo": "thesis ch. 7 on MuJoCo: one lap, contract verdicts, report",
    "plan": "plan the optimal accepting run of an experiment (top layer only)",
    "run": "run an experiment file through the hierarchy and write a run directory",
    "bench": "run a benchmark (ours vs a baseline in the same run)",
    "sweep": "grid/random search over experiment parameters (resumable, local or Dask)",
    "tune": "Optuna tuning over a sweep file's parameters (resumable, local or Dask)",
    "envelope": "largest wheel asymmetry / latency at which each contract still holds",
    "calibrate": "fit MuJoCo robot knobs to a recorded run; writes a robot preset",
    "compare": "sim-to-real gap of a recorded run: replay on ideal/nominal/calibrated sims",
    "view": "replay a recorded run in meshcat (or export it as HTML)",
    "video": "render a recorded run offscreen (MuJoCo, EGL) to MP4 or GIF",
    "lab": "the real robots: check the radio and mocap, run an experiment",
    "scenarios": "generate valid experiment files (grids, rooms, teams, Dwyer patterns)",
    "study": "contract study over a folder of experiment files (margins, failures)",
}


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser; the commands named in ``commands`` (default: all) get their full parsers,
    the others only a name and a help line (enough for ``hiercon --help``)."""
    full = set(COMMANDS) if commands is None else set(commands)
    parser = argparse.ArgumentParser(
        prog="hiercon", description="Contract-based hierarchical control of Elisa-3 teams, physics in the loop.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hiercon_mj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        if name not in full:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        try:
            module = importlib.import_module(f"hiercon_mj.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hiercon_mj.commands.{name}":
                continue  # not built yet
            raise
        module.register(sub)
    return add_exit_codes(parser)  # every command's --help ends with the exit codes


def command_name(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not an option), or None."""
    for word in argv:
        if not word.startswith("-"):
            return word
    return None


def _silence_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so the interpreter's final flush does not fail."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in the cause/context chain of ``exc``."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hiercon`` console script; returns the process exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        # Headless: MuJoCo/dm_control would otherwise probe GLFW (and warn) before falling back.
        os.environ.setdefault("MUJOCO_GL", "egl")
    name = command_name(argv) or "hiercon"
    try:
        parser = build_parser([name] if name in COMMANDS else [])
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return ExitCode.USAGE
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows up here, not at the interpreter's exit
        return code
    except HierconError as exc:
        print(f"hiercon {name}: error: {exc}", file=sys.stderr)
        return for_exception(exc)
    except KeyboardInterrupt:
        print(f"hiercon {name}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except ImportError as exc:
        # Ctrl-C inside a native extension's initialisation (scipy's HiGHS) surfaces as an ImportError
        # raised from the KeyboardInterrupt: it is still an interrupt, not an error
        if not _caused_by_interrupt(exc):
            raise
        print(f"hiercon {name}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:
        _silence_stdout()
        return ExitCode.BROKEN_PIPE


if __name__ == "__main__":
    raise SystemExit(main())
