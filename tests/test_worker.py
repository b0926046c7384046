"""The worker-thread helper: idempotent start and stop, one thread at a time, restartable."""

from __future__ import annotations

import threading
import time

import pytest

from hiercon_mj.worker import Worker


def _named(name: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == name]


def test_start_twice_runs_one_thread_and_stop_ends_it() -> None:
    ticks: list[float] = []
    started = threading.Event()

    def loop() -> None:
        started.set()
        while w.keep_running.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.001)

    w = Worker(loop, name="test-worker-a")
    assert not w.alive
    w.start()
    w.start()  # idempotent: still one thread
    assert started.wait(5.0)
    assert w.alive and len(_named("test-worker-a")) == 1
    assert _named("test-worker-a")[0].daemon
    w.stop(timeout=5.0)
    assert not w.alive and not w.keep_running.is_set()
    assert _named("test-worker-a") == []
    n = len(ticks)
    time.sleep(0.01)
    assert len(ticks) == n  # the loop really ended
    w.stop()  # idempotent


def test_restart_after_stop() -> None:
    runs: list[int] = []

    def loop() -> None:
        runs.append(1)
        w.keep_running.wait(0)  # returns at once: a one-shot target

    w = Worker(loop, name="test-worker-b")
    for _ in range(3):
        w.start()
        w.stop(timeout=5.0)
    assert len(runs) == 3


def test_stop_from_inside_the_thread_does_not_deadlock() -> None:
    done = threading.Event()

    def loop() -> None:
        w.stop()
        done.set()

    w = Worker(loop, name="test-worker-c")
    w.start()
    assert done.wait(5.0)


def test_target_must_be_callable() -> None:
    with pytest.raises(TypeError, match="callable"):
        Worker(42, name="x")  # type: ignore[arg-type]
