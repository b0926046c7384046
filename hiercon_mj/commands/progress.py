"""Progress bars (tqdm, on stderr) for the commands that take more than a couple of seconds.

A bar is shown only when stderr is a terminal and the command is not ``--quiet``; in scripts, CI, pipes
and tests nothing extra is printed. ``HIERCON_PROGRESS=0`` turns bars off, ``=1`` forces them on (for a
terminal that does not say it is one).
"""

from __future__ import annotations

import os
import sys
import threading
from typing import IO, Any


def bars_enabled(*, quiet: bool = False, stream: IO[str] | None = None) -> bool:
    """Whether to draw progress bars on ``stream`` (default stderr): a terminal, not ``quiet``,
    ``HIERCON_PROGRESS`` not ``0`` (``1`` forces bars on)."""
    if quiet:
        return False
    env = os.environ.get("HIERCON_PROGRESS", "")
    if env == "0":
        return False
    if env == "1":
        return True
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def _tqdm(**kwargs: Any) -> Any:
    from tqdm import tqdm

    return tqdm(dynamic_ncols=True, leave=False, **kwargs)


_OPEN_FORMAT = "{desc}: t = {n:.1f} s [{elapsed}]"
_GOAL_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| t = {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]"


class RunProgress:
    """A bar over one run's driver time: the runner's ``progress(t, t_goal)`` callback.

    The bar's total is ``t_goal`` [s of driver time] once it is known (``run.duration``, or estimated from
    the plan's progress), so tqdm's ETA is the wall time left at the current real-time factor.

    Args:
        desc: label in front of the bar (the experiment's name).
        enabled: draw the bar (see :func:`bars_enabled`); when false every call does nothing.
        stream: where to draw (default stderr).
    """

    def __init__(self, desc: str, *, enabled: bool, stream: IO[str] | None = None) -> None:
        self.enabled = enabled
        self.calls = 0
        self._desc = desc
        self._stream = stream
        self._bar: Any = None

    def start(self) -> None:
        """Draw the bar (at ``t = 0``); the first call does it too."""
        if self.enabled and self._bar is None:
            self._bar = _tqdm(desc=self._desc, total=None, unit="s", file=self._stream or sys.stderr,
                              bar_format=_OPEN_FORMAT)

    def __call__(self, t: float, t_goal: float | None) -> None:
        self.calls += 1
        self.start()
        if self._bar is None:
            return
        if t_goal is not None and t_goal > 0:
            self._bar.total = max(float(t_goal), float(t))
            self._bar.bar_format = _GOAL_FORMAT
        self._bar.n = float(t)
        self._bar.refresh()

    def close(self) -> None:
        """Remove the bar (call before printing the results); a later call draws a new one."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self.enabled = False


#: A bar over weighted work (a fraction of the total, no unit worth showing): percent, elapsed and ETA.
WORK_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]"


class Ticker:
    """A bar for a task whose steps cannot be counted from outside: ``stage(done, text)`` sets the work done
    and its label, and a background thread redraws it every ``interval`` seconds so the elapsed time (and,
    from the second update on, tqdm's ETA) keep moving while a step runs. A context manager.

    ``total`` is the work in any unit (steps, or estimated seconds of simulation: ``done`` may be a float);
    ``bar_format`` a tqdm format (:data:`WORK_FORMAT` for percent-only bars); ``set_total`` corrects an
    estimated total on the way.
    """

    def __init__(self, desc: str, *, total: float, enabled: bool, interval: float = 0.5,
                 stream: IO[str] | None = None, bar_format: str | None = None, unit: str = "step") -> None:
        self.enabled = enabled
        self.total = total
        self.done = 0.0
        self._bar = (_tqdm(desc=desc, total=total, unit=unit, file=stream or sys.stderr, bar_format=bar_format)
                     if enabled else None)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self._bar is not None:
            self._thread = threading.Thread(target=self._tick, args=(interval,), daemon=True,
                                            name="hiercon-progress")
            self._thread.start()

    def _tick(self, interval: float) -> None:
        while not self._stop.wait(interval):
            bar = self._bar
            if bar is not None:
                bar.refresh()

    def stage(self, done: float, text: str) -> None:
        """``done`` of the work finished; ``text`` says what runs now."""
        self.done = done
        if self._bar is not None:
            self._bar.n = done
            self._bar.set_postfix_str(text, refresh=True)

    def set_total(self, total: float) -> None:
        """Correct the total (an estimate that turned out too small or too large)."""
        self.total = total
        if self._bar is not None:
            self._bar.total = total
            self._bar.refresh()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Ticker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
