"""Where sweep points run: in this process, on a local process pool, or on a Dask cluster — one interface.

Each executor takes plain-data payloads for a top-level function (``run_point``) and hands back futures.
The caller keeps at most :attr:`Executor.capacity` payloads in flight (:func:`drain`), so nothing is
queued that has not started: Ctrl-C then means *stop submitting* — the points not started are never
started, the running ones finish and are stored (a second Ctrl-C abandons them; they run again on resume).

Pool workers ignore SIGINT (a terminal's Ctrl-C goes to the whole process group): only this process
decides what stops.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager, suppress
from typing import Any, Protocol

from hiercon_mj.errors import ConfigError

PointFn = Callable[[dict[str, Any]], dict[str, Any]]


class Executor(Protocol):
    """Runs ``fn(payload)`` somewhere; at most ``capacity`` at a time are useful."""

    capacity: int

    def submit(self, fn: PointFn, payload: dict[str, Any]) -> Any:
        """Start ``fn(payload)``; returns a future (``.done()``, ``.result()``)."""

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        """The finished ones among ``futures`` after at most ``timeout`` seconds (maybe none)."""

    def abandon(self, futures: Sequence[Any]) -> None:
        """Stop the running ``futures`` without their results."""


class _Done:
    """A finished future (the inline executor's)."""

    def __init__(self, value: dict[str, Any]) -> None:
        self._value = value

    def done(self) -> bool:
        return True

    def result(self) -> dict[str, Any]:
        return self._value


class InlineExecutor:
    """Runs each point at submission, in this process (``workers = 0``): Ctrl-C reaches the run itself,
    which ends as ``interrupted`` (that row is not stored)."""

    capacity = 1

    def submit(self, fn: PointFn, payload: dict[str, Any]) -> _Done:
        return _Done(fn(payload))

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        return list(futures)

    def abandon(self, futures: Sequence[Any]) -> None:
        pass


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class PoolExecutor:
    """A local ``spawn`` process pool of ``workers`` processes that ignore SIGINT."""

    def __init__(self, workers: int) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.capacity = workers
        # spawn: workers start clean (no inherited MuJoCo/CasADi threads or open log files from the parent)
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_ignore_sigint)
        self._started = False

    def submit(self, fn: PointFn, payload: dict[str, Any]) -> Any:
        if self._started:
            return self._pool.submit(fn, payload)
        # The pool spawns all its workers at the first submit. An ignored SIGINT is inherited through
        # exec, so a Ctrl-C during the workers' start-up cannot kill one before its initializer runs.
        self._started = True
        with _sigint_ignored():
            return self._pool.submit(fn, payload)

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as fwait

        done, _ = fwait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
        return list(done)

    def abandon(self, futures: Sequence[Any]) -> None:
        for f in futures:
            f.cancel()
        # the pool has no public way to stop a running call: end its worker processes
        for p in list(getattr(self._pool, "_processes", {}).values()):
            p.terminate()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor:
    """A Dask distributed scheduler; capacity = the cluster's worker threads (re-read as it scales)."""

    def __init__(self, address: str) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - the sweep extra
            raise ConfigError("`--scheduler` needs dask distributed (pip install 'hiercon_mj[sweep]')") from exc
        try:
            self._client = Client(address, timeout=30)
        except OSError as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from exc
        self._capacity_at = 0.0
        self._capacity = 1

    @property
    def capacity(self) -> int:
        now = time.monotonic()
        if now - self._capacity_at > 1.0:
            self._capacity = max(1, sum(self._client.nthreads().values()))
            self._capacity_at = now
        return self._capacity

    def submit(self, fn: PointFn, payload: dict[str, Any]) -> Any:
        return self._client.submit(fn, payload, key=f"hiercon-point-{payload['key']}-{time.monotonic_ns()}",
                                   pure=False)

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        from distributed import wait as dwait

        with suppress(TimeoutError):
            dwait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED")
        return [f for f in futures if f.done()]

    def abandon(self, futures: Sequence[Any]) -> None:
        self._client.cancel(list(futures), force=True)

    def close(self) -> None:
        self._client.close()


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def open_executor(workers: int | None, scheduler: str | None, n_points: int) -> Iterator[Executor]:
    """The executor for ``workers`` (None: CPU count, at most ``n_points``; 0: this process) or a Dask
    ``scheduler`` address.

    Raises:
        ConfigError: the scheduler cannot be reached or dask is missing.
    """
    import os

    if scheduler is not None:
        ex: Any = DaskExecutor(scheduler)
    elif workers == 0 or (workers is None and n_points <= 1):
        ex = InlineExecutor()
    else:
        ex = PoolExecutor(workers or max(1, min(os.cpu_count() or 1, n_points)))
    try:
        yield ex
    finally:
        if hasattr(ex, "close"):
            ex.close()


def drain(executor: Executor, fn: PointFn, payloads: Iterable[dict[str, Any]],
          store: Callable[[dict[str, Any]], None], *, say: Callable[[str], None] | None = None) -> bool:
    """Run ``fn`` over ``payloads`` with at most ``executor.capacity`` in flight, ``store`` each result as
    it arrives (in this thread). Returns True when Ctrl-C stopped it before every payload ran.

    Ctrl-C: nothing more is submitted; the running points finish and are stored; a second Ctrl-C abandons
    them. ``store`` raising KeyboardInterrupt (a run that saw the Ctrl-C itself) counts as the first.
    """
    say = say or (lambda m: print(m, file=sys.stderr, flush=True))
    todo = iter(payloads)
    in_flight: list[Any] = []
    stopping = False
    exhausted = False
    while True:
        try:
            while not stopping and not exhausted and len(in_flight) < executor.capacity:
                nxt = next(todo, None)
                if nxt is None:
                    exhausted = True
                    break
                in_flight.append(executor.submit(fn, nxt))
            if not in_flight:
                return stopping
            for fut in executor.wait(in_flight, timeout=0.25):
                in_flight.remove(fut)
                store(fut.result())
        except KeyboardInterrupt:
            if stopping:
                say(f"hiercon sweep: abandoning {len(in_flight)} running point(s); they run again on resume")
                executor.abandon(in_flight)
                return True
            stopping = True
            running = [f for f in in_flight if not f.done()]
            if running:
                say(f"hiercon sweep: Ctrl-C: nothing more starts; finishing {len(running)} running point(s) "
                    "(Ctrl-C again to abandon them)")
