"""One background worker thread with an idempotent start/stop: :class:`Worker`.

The radio link, the safety watchdog, the real-time plant and the NatNet server emulator each run one
loop in a daemon thread that keeps going while :attr:`Worker.keep_running` is set::

    self._worker = Worker(self._run, name="elisa3-radio")
    self._running = self._worker.keep_running      # the loop's condition: while self._running.is_set()
    ...
    self._worker.start()                           # no-op while the thread is alive
    self._worker.stop(timeout=1.0)                 # clear the flag, join, forget the thread; idempotent
"""

from __future__ import annotations

import threading
from collections.abc import Callable

__all__ = ["Worker"]


class Worker:
    """A daemon thread running ``target()`` while :attr:`keep_running` is set.

    Args:
        target: the loop; it should return soon after :attr:`keep_running` is cleared.
        name: the thread's name (shown in tracebacks and ``threading.enumerate()``).
    """

    def __init__(self, target: Callable[[], object], *, name: str) -> None:
        if not callable(target):
            raise TypeError(f"worker target must be callable, got {target!r}")
        self.target = target
        self.name = name
        #: Set while the worker should keep looping; cleared by :meth:`stop`.
        self.keep_running = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        """Whether the thread is running."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Set :attr:`keep_running` and start the thread; a no-op while it is alive (idempotent)."""
        if self.alive:
            return
        self.keep_running.set()
        self._thread = threading.Thread(target=self.target, name=self.name, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Clear :attr:`keep_running` and wait up to ``timeout`` [s] for the thread to end (idempotent).

        A thread still busy after ``timeout`` is left to finish on its own (it is a daemon thread).
        """
        self.keep_running.clear()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=timeout)

    def __repr__(self) -> str:
        return f"Worker({self.name!r}, alive={self.alive})"
