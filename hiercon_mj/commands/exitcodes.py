"""Exit statuses of the ``hiercon`` command, in one place (the README's "Exit codes" table and ``--help``).

``hiercon run`` (and ``demo``, ``lab run``) map the run's summary onto them; every other command uses
0, 1, 2 and 130. :func:`for_exception` maps an error that reached the CLI's entry point.
"""

from __future__ import annotations

import argparse
import enum

from hiercon_mj.errors import ConfigError, SpecError, WorkspaceError


class ExitCode(enum.IntEnum):
    """The process exit status of a ``hiercon`` command (meanings in :data:`MEANINGS`)."""

    OK = 0
    ERROR = 1
    USAGE = 2
    SPEC_NOT_SATISFIED = 3
    CONTRACT_VIOLATED = 4
    STOPPED = 5
    INTERRUPTED = 130
    BROKEN_PIPE = 141


#: What each exit status means.
MEANINGS: dict[ExitCode, str] = {
    ExitCode.OK: "success; for a run: every contract holds and the specification is satisfied",
    ExitCode.ERROR: "an error while running (driver fault, solver or planner failure, failed lab check)",
    ExitCode.USAGE: "bad usage or input: unknown option, unreadable or malformed file, bad value, --out exists",
    ExitCode.SPEC_NOT_SATISFIED: "a run ended but its specification is not satisfied (e.g. --duration < a lap)",
    ExitCode.CONTRACT_VIOLATED: "a run in which a contract (P1, P2, P3) or an assumption was violated",
    ExitCode.STOPPED: "a run stopped early: no plan, unrecoverable, stalled or timed out",
    ExitCode.INTERRUPTED: ("interrupted by Ctrl-C (SIGINT); a run directory is left complete or not at all, and "
                           "never in place of a complete run"),
    ExitCode.BROKEN_PIPE: "the reader of the output went away (e.g. `hiercon plan FILE --json | head`)",
}

#: One line per exit status, for ``hiercon --help`` (the README's table says the same).
EPILOG = "exit status:\n" + "\n".join(f"  {int(code):>3}  {text}" for code, text in MEANINGS.items())


def add_exit_codes(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Put :data:`EPILOG` at the end of the ``--help`` of ``parser`` and of every subcommand parser under it
    (recursively: ``hiercon lab run``), keeping a parser's own epilog before it; returns ``parser``.

    The formatter becomes :class:`argparse.RawDescriptionHelpFormatter` where the parser had the default one,
    so the table keeps its lines.
    """
    if EPILOG not in (parser.epilog or ""):
        parser.epilog = f"{parser.epilog}\n\n{EPILOG}" if parser.epilog else EPILOG
    if parser.formatter_class is argparse.HelpFormatter:
        parser.formatter_class = argparse.RawDescriptionHelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                add_exit_codes(child)
    return parser


#: Run verdicts that mean the run stopped before its goal (:data:`ExitCode.STOPPED`).
STOPPED_VERDICTS = ("no_plan", "unrecoverable", "stalled", "timeout")


def for_summary(summary: dict) -> ExitCode:
    """The exit status of a finished run from its ``summary.json`` object.

    Precedence: interrupted (130) > error (1) > stopped early (5) > specification not satisfied (3) > a
    governing contract or an assumption violated (4) > success (0). In hardware mode the thesis's P1 is
    reported but not governing (``"governing": false``), so it does not decide the status.
    """
    verdict = summary.get("verdict")
    if summary.get("interrupted") or verdict == "interrupted":
        return ExitCode.INTERRUPTED
    if verdict == "error":
        return ExitCode.ERROR
    if verdict in STOPPED_VERDICTS:
        return ExitCode.STOPPED
    if not summary.get("spec_satisfied"):
        return ExitCode.SPEC_NOT_SATISFIED
    c = summary.get("contracts") or {}
    judged = [v for k, v in c.items() if k not in ("assumptions", "blame") and isinstance(v, dict)
              and v.get("governing", True)]
    judged += [v for v in (c.get("assumptions") or {}).values() if isinstance(v, dict)]
    if any(not v.get("holds", True) for v in judged):
        return ExitCode.CONTRACT_VIOLATED
    return ExitCode.OK


#: Errors that mean the input (a file, an option value) is bad: exit status 2, not 1.
INPUT_ERRORS: tuple[type[BaseException], ...] = (ConfigError, SpecError, WorkspaceError)


def for_exception(exc: BaseException) -> ExitCode:
    """The exit status for an exception that reached the CLI: 130 for Ctrl-C, 2 for bad input, else 1."""
    if isinstance(exc, KeyboardInterrupt):
        return ExitCode.INTERRUPTED
    if isinstance(exc, INPUT_ERRORS):
        return ExitCode.USAGE
    return ExitCode.ERROR
