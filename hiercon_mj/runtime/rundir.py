"""Atomic run directories: a run is written under a hidden temporary name and renamed when complete.

A run directory at its final name always has its ``summary.json`` (and the closed log): whatever the
moment of a Ctrl-C or a crash, ``--out`` either holds a finished run (possibly ``"interrupted"``) or
nothing. The temporary directory is ``.<name>.partial-<pid>`` beside the final one (same filesystem,
so the rename is atomic); one left by a killed process (``kill -9``, power loss) is removed by the next
run into the same ``--out`` once its process is gone.

A finished run replaces the previous run at ``--out`` only when it is *complete* (its verdict is neither
``"interrupted"`` nor ``"error"``): an interrupted or faulted rerun is kept beside the previous run as
``<name>-interrupted-<YYYYmmdd-HHMMSS>`` (``-error-``), which stays as it was. Outputs that later commands
write into a run directory (:data:`DERIVED_NAMES`: ``video.mp4``, ``calibration/``, ``compare/``, ...) are
never deleted by a later run: a previous run that holds any is kept whole as
``<name>-previous-<YYYYmmdd-HHMMSS>`` (its time: when its summary was written) instead of being deleted.
They are not carried into the new run, because they describe the run they were made from (a video of the
old run inside the new one would show another run). :class:`Committed` says where everything went.

:func:`check_out` is called before anything runs (refuse or allow a replacement), :func:`require_complete`
by the commands that read a run (``view``, ``video``, ``calibrate``, ``compare``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from hiercon_mj.errors import ConfigError
from hiercon_mj.runtime.log import CONFIG_NAME, LOG_NAME, SUMMARY_NAME, RunDirectory

#: Top-level names a directory may hold and still count as a run directory (which ``--force`` may replace).
RUN_DIR_NAMES = frozenset({CONFIG_NAME, LOG_NAME, SUMMARY_NAME, "report.md", "figures", "calibration", "compare",
                           "video.mp4", "video.gif", "replay.html",
                           # the sample tables (hiercon_mj.runtime.tables)
                           "samples.parquet", "mid.parquet", "samples.csv", "mid.csv", "tables.json"})
#: Names in :data:`RUN_DIR_NAMES` that a run never writes itself: later commands (``hiercon video``,
#: ``calibrate``, ``compare``, the HTML export) write them into a run directory. A later run never deletes them.
DERIVED_NAMES = frozenset({"calibration", "compare", "video.mp4", "video.gif", "replay.html"})
#: Verdicts of a run that did not finish its job: such a run never replaces a previous complete run.
INCOMPLETE_VERDICTS = ("interrupted", "error")


def holds_run(path: Path) -> bool:
    """True when the directory ``path`` holds (part of) a run: a config, a log or a summary."""
    return any((path / n).exists() for n in (CONFIG_NAME, LOG_NAME, SUMMARY_NAME))


def derived_names(path: Path) -> list[str]:
    """The entries of run directory ``path`` written by later commands (:data:`DERIVED_NAMES`), sorted; an
    empty directory holds nothing to keep and is not one."""
    return sorted(n for n in DERIVED_NAMES if (path / n).exists()
                  and not ((path / n).is_dir() and not any((path / n).iterdir())))


def holds_complete_run(path: Path) -> bool:
    """True when ``path`` holds a complete run: a ``summary.json`` whose verdict is not in
    :data:`INCOMPLETE_VERDICTS` and a properly closed ``log.mcap``."""
    try:
        summary = json.loads((path / SUMMARY_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return (isinstance(summary, dict) and summary.get("verdict") not in INCOMPLETE_VERDICTS
            and not summary.get("interrupted") and log_closed(path / LOG_NAME))


def sibling_name(final: Path, tag: str, stamp: float | None = None) -> Path:
    """A fresh visible sibling of ``final``: ``<name>-<tag>-<YYYYmmdd-HHMMSS>`` (local time of ``stamp``,
    default now; ``-2``, ``-3``... appended if taken)."""
    root = final.with_name(f"{final.name}-{tag}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(stamp))}")
    candidate, k = root, 2
    while candidate.exists():
        candidate = root.with_name(f"{root.name}-{k}")
        k += 1
    return candidate


@dataclasses.dataclass(frozen=True)
class Committed:
    """Where :meth:`AtomicRunDir.commit` put things.

    Attributes:
        path: the new run's directory (``--out``, or a sibling when the previous run was kept there).
        kept_previous: the new run is incomplete and the complete previous run stays at ``--out``.
        previous_moved_to: the previous run was kept whole under this name (it held derived outputs), or None.
        derived: the derived outputs the previous run holds (kept with it), sorted names.
    """

    path: Path
    kept_previous: bool = False
    previous_moved_to: Path | None = None
    derived: tuple[str, ...] = ()

    def note(self, final: Path) -> str:
        """Words for the one ``run directory:`` line: ``""``, or ``" (...)"`` saying what happened to the
        previous run at ``final``."""
        things = ", ".join(self.derived)
        if self.kept_previous:
            return (f" (not complete, so the previous run in {final} is kept as it was"
                    + (f", with its {things})" if things else ")"))
        if self.previous_moved_to is not None:
            return f" (the previous run, with its {things}, is kept whole as {self.previous_moved_to})"
        return ""


def foreign_names(path: Path) -> list[str]:
    """The entries of directory ``path`` that are not a run's (:data:`RUN_DIR_NAMES`) nor hidden."""
    return sorted(p.name for p in path.iterdir() if not p.name.startswith(".") and p.name not in RUN_DIR_NAMES)


def check_out(out: str | Path, *, overwrite: bool = False) -> Path:
    """Check that ``out`` may receive a run (before anything is built or run); returns it as a Path.

    ``out`` may be missing, or a directory that holds no run (its files are kept: a sweep puts a point's
    preset files there first); with ``overwrite`` it may also hold a run (complete or not), which is
    replaced when the new run is complete.

    Raises:
        ConfigError: ``out`` is a file; or it holds a run and ``overwrite`` is false (the message says
            whether the run is complete and how to replace it); or, with ``overwrite``, it holds files
            that are not a run's beside the run (never deleted).
    """
    out = Path(out)
    if not out.exists():
        return out
    if not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file, not a directory")
    if not holds_run(out):
        leftovers = [n for n in ("report.md", "figures") if (out / n).exists() and not (
            (out / n).is_dir() and not any((out / n).iterdir()))]
        if leftovers:
            raise ConfigError(f"--out {str(out)!r} holds {' and '.join(leftovers)} but no run; remove them or "
                              "choose another --out")
        return out
    if not overwrite:
        state = "a complete run" if (out / SUMMARY_NAME).is_file() else "an incomplete run (no summary.json)"
        raise ConfigError(f"--out {str(out)!r} already holds {state}; pass --force to replace it, or choose "
                          "another --out")
    foreign = foreign_names(out)
    if foreign:
        raise ConfigError(f"--out {str(out)!r} holds a run and other files ({', '.join(foreign[:3])}"
                          f"{', ...' if len(foreign) > 3 else ''}); it is never replaced: choose another --out")
    return out


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_partials(final: Path) -> None:
    """Remove ``.<name>.partial-<pid>`` / ``.<name>.old-<pid>`` siblings left by processes that are gone."""
    parent = final.parent
    if not parent.is_dir():
        return
    for kind in ("partial", "old"):
        for p in parent.glob(f".{final.name}.{kind}-*"):
            pid = p.name.rsplit("-", 1)[-1]
            if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                shutil.rmtree(p, ignore_errors=True)


class AtomicRunDir:
    """A run directory written at a temporary name and moved to ``final`` by :meth:`commit`.

    Args:
        final: the run directory's final path (``--out``).
        overwrite: replace ``final`` if it already holds a run (checked by :func:`check_out`).

    Raises:
        ConfigError: from :func:`check_out`.
    """

    def __init__(self, final: str | Path, *, overwrite: bool = False) -> None:
        self.final = check_out(final, overwrite=overwrite)
        self.overwrite = overwrite
        self.temp = self.final.parent / f".{self.final.name}.partial-{os.getpid()}"
        self.committed = False

    def create(self) -> RunDirectory:
        """Make the temporary directory (and ``figures/``); returns its :class:`RunDirectory`."""
        self.final.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_partials(self.final)
        if self.temp.exists():
            shutil.rmtree(self.temp)
        return RunDirectory(self.temp).create()

    def commit(self, *, complete: bool = True) -> Committed:
        """Move the finished run to its final name (or beside it); returns where things went.

        A missing or empty final directory is replaced by one rename. Into a directory that holds other
        files and no run, the run's entries are moved one by one, ``summary.json`` last (those files are
        never moved or deleted). A previous run there (``overwrite``) is replaced only when ``complete``
        (the new run's verdict is not in :data:`INCOMPLETE_VERDICTS`) or when it is itself incomplete;
        otherwise the new run goes to ``<name>-interrupted-<time>`` beside it. A replaced previous run is
        deleted, unless it holds derived outputs (:data:`DERIVED_NAMES`): then it is kept whole as
        ``<name>-previous-<time>``.
        """
        check_out(self.final, overwrite=self.overwrite)  # nothing appeared there meanwhile
        if self.final.exists() and not holds_run(self.final) and any(self.final.iterdir()):
            entries = sorted(self.temp.iterdir(), key=lambda p: p.name == SUMMARY_NAME)
            for entry in entries:
                target = self.final / entry.name
                if target.is_dir() and not any(target.iterdir()):
                    target.rmdir()  # an empty figures/ (check_out refused a full one)
                entry.rename(target)
            self.temp.rmdir()
            self.committed = True
            return Committed(self.final)
        if self.final.exists() and holds_run(self.final):
            derived = tuple(derived_names(self.final))
            if not complete and holds_complete_run(self.final):
                beside = sibling_name(self.final, _incomplete_tag(self.temp))
                self.temp.rename(beside)
                self.committed = True
                return Committed(beside, kept_previous=True, derived=derived)
            if derived:
                summary = self.final / SUMMARY_NAME
                when = (summary if summary.exists() else self.final).stat().st_mtime
                kept = sibling_name(self.final, "previous", when)
                self.final.rename(kept)
                self.temp.rename(self.final)
                self.committed = True
                return Committed(self.final, previous_moved_to=kept, derived=derived)
        old: Path | None = None
        if self.final.exists():
            if any(self.final.iterdir()):
                old = self.final.parent / f".{self.final.name}.old-{os.getpid()}"
                if old.exists():
                    shutil.rmtree(old)
                self.final.rename(old)
            else:
                self.final.rmdir()
        self.temp.rename(self.final)
        self.committed = True
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return Committed(self.final)

    def discard(self) -> None:
        """Remove the temporary directory (a run that never started: nothing is left behind)."""
        shutil.rmtree(self.temp, ignore_errors=True)


def _incomplete_tag(run_dir: Path) -> str:
    """``"error"`` when the summary in ``run_dir`` says the run faulted, else ``"interrupted"``."""
    try:
        verdict = json.loads((run_dir / SUMMARY_NAME).read_text(encoding="utf-8")).get("verdict")
    except (OSError, ValueError, AttributeError):
        verdict = None
    return "error" if verdict == "error" else "interrupted"


@contextlib.contextmanager
def deferred_sigint(note: str | None = None, *, reraise: bool = True) -> Iterator[list[int]]:
    """Hold back Ctrl-C while the body runs (the end of a run: closing the log, writing the summary).

    Yields the list of signals held back. At the end, the original handler is restored and, with
    ``reraise``, a held-back Ctrl-C is raised as ``KeyboardInterrupt``. ``note`` is printed to stderr at
    the first held-back Ctrl-C. Outside the main thread (where signals cannot be handled), and in a process
    that ignores SIGINT, it does nothing.
    """
    pending: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield pending
        return
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # a process that ignores Ctrl-C (a sweep's pool worker: its parent decides) has nothing to hold
        yield pending
        return

    def hold(signum: int, frame: object) -> None:
        if not pending and note:
            print(note, file=sys.stderr, flush=True)
        pending.append(signum)

    try:
        previous = signal.signal(signal.SIGINT, hold)
    except ValueError:  # not the main interpreter
        yield pending
        return
    try:
        yield pending
    finally:
        signal.signal(signal.SIGINT, previous)
    if reraise and pending and previous is signal.default_int_handler:
        raise KeyboardInterrupt


#: The MCAP magic bytes: a log starts with them and, once properly closed, ends with them.
MCAP_MAGIC = b"\x89MCAP0\r\n"


def log_closed(path: Path) -> bool:
    """True when the MCAP file ``path`` starts and ends with the MCAP magic (it was closed properly);
    reads 16 bytes."""
    try:
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(0, 2)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), 2)
            tail = f.read(len(MCAP_MAGIC))
    except OSError:
        return False
    return head == MCAP_MAGIC and tail == MCAP_MAGIC


def require_complete(path: str | Path, *, what: str) -> Path:
    """The run directory of ``path`` (a run directory or its ``log.mcap``), checked to be complete.

    Complete: it is not a temporary ``.partial`` directory, and its ``log.mcap`` exists and was closed
    properly. (A log without ``summary.json``, such as a synthetic calibration log, is complete; a run
    written by ``hiercon run`` always has both.) ``what`` names the command (``"hiercon view"``) where the
    message says what it takes; the message does not start with it (the CLI puts ``hiercon view: error:``
    in front of every error).

    Raises:
        ConfigError: no such directory, a file that is not a log (an experiment file: run it first), a
            directory without a log, a run still being written or left by a killed process, or a log that
            was never closed; the message says which and what to do.
    """
    p = Path(path)
    run_dir = p.parent if p.suffix == ".mcap" else p
    log = run_dir / LOG_NAME
    if p.is_file() and p.suffix != ".mcap":
        hint = (f"; it looks like an experiment file: run it first (hiercon run {p}) and give {what} the run "
                "directory it writes" if p.suffix == ".toml" else "")
        raise ConfigError(f"{str(p)!r} is a file, not a run directory ({what} takes a run directory holding "
                          f"{LOG_NAME}){hint}")
    if not run_dir.is_dir():
        raise ConfigError(f"no run directory {str(run_dir)!r}: no such directory")
    if ".partial-" in run_dir.name:
        raise ConfigError(f"{str(run_dir)!r} is a run still being written (or left by a killed process); "
                          "use the run directory it becomes")
    if not log.is_file():
        raise ConfigError(f"no run log at {str(log)!r}: not a run directory")
    if not log_closed(log):
        state = "" if (run_dir / SUMMARY_NAME).is_file() else " and it has no summary.json"
        raise ConfigError(f"{str(run_dir)!r} is an incomplete run: its log was never closed (the process "
                          f"was killed while it ran){state}; run it again with --force")
    return run_dir
