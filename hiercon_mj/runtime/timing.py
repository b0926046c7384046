r"""Where a run's loop time goes: wall time per stage of the hierarchy, for ``hiercon bench fullstack``.

A :class:`LoopTimer` given to :class:`~hiercon_mj.runtime.hierarchy.Hierarchy` (``timer=``; off by default)
wraps, on that one run's objects only, the calls the loop makes and adds up each call's *exclusive* wall
time (its own time less that of the timed calls it makes) under a stage:

=============  =============================================================================================
``physics``    ``mj_step`` (MuJoCo's own step timer, ``data.timer[mjTIMER_STEP]``; 0 for other drivers)
``driver``     the rest of ``observe`` / ``command`` / ``wait_until`` (radio, latency queue, pose sampling,
               odometry)
``sense``      the estimator and the cell look-ups of truth and estimate (every estimator tick)
``top``        the top layer at period boundaries: deviations, completion, holds, replans, stall checks
``middle``     each robot's x_m update and MPC solve (every T)
``bottom``     each robot's reference + tracker + wheel map, and the wheel feedback (every tracker tick)
``monitors``   the in-memory recording and live contract monitors (Recorder, LiveMonitor, sample tables,
               status lines, any other observer)
``log``        the run log: message encoding and MCAP writing (LogObserver, FoxgloveObserver, the writer)
``other``      the loop's own remainder (wall time not in any stage: loop bookkeeping, events, the timers)
=============  =============================================================================================

Nothing is wrapped unless a timer is given, so an untimed run pays nothing. A timed run pays two
``perf_counter`` calls per timed call (a few per cent of the loop; ``hiercon bench fullstack`` reports the
rtf of untimed runs and the fractions of a separate timed one).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

#: Stages in report order (see the module docstring).
STAGES: tuple[str, ...] = ("physics", "driver", "sense", "top", "middle", "bottom", "monitors", "log", "other")


class LoopTimer:
    """Exclusive time [s] per stage of one run (module docstring); :meth:`fractions` after the run.

    Args:
        clock: ``"wall"`` (``time.perf_counter``, default) or ``"thread"`` (``time.thread_time``: CPU time of
            the loop's thread, what a loaded machine does not distort; each timed call then costs two
            thread-clock reads, about 0.2 µs each, instead of two wall-clock reads). With ``"thread"``,
            MuJoCo's step timer (wall) cannot split the physics out of the driver: :attr:`physics_s`, when
            set before the run ends, is that split (``hiercon bench fullstack`` sets it to the CPU time of
            the same run's wheel commands replayed into bare MuJoCo); otherwise physics stays in ``driver``.
    """

    def __init__(self, clock: str = "wall") -> None:
        if clock not in ("wall", "thread"):
            raise ValueError(f"`clock` must be 'wall' or 'thread', got {clock!r}")
        self.clock = clock
        self._clock: Callable[[], float] = time.perf_counter if clock == "wall" else time.thread_time
        self.physics_s: float | None = None
        self._acc: dict[str, float] = dict.fromkeys(STAGES, 0.0)  # what the wrappers add to
        self.seconds: dict[str, float] = self._acc  # frozen at finish (later calls, e.g. the log's close, don't count)
        self.calls: dict[str, int] = dict.fromkeys(STAGES, 0)
        self.wall = 0.0
        self._nested = 0.0
        self._driver: Any = None

    def wrap(self, fn: Callable[..., Any], stage: str) -> Callable[..., Any]:
        """``fn`` timed under ``stage`` (exclusive of the timed calls it makes)."""
        seconds, calls, clock = self._acc, self.calls, self._clock

        def timed(*args: Any, **kwargs: Any) -> Any:
            saved = self._nested
            self._nested = 0.0
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                el = clock() - t0
                seconds[stage] += el - self._nested
                calls[stage] += 1
                self._nested = saved + el

        return timed

    # -- instrumenting one run ---------------------------------------------------------------------------
    def instrument(self, run: Any) -> None:
        """Wrap the hierarchy's own stages and its driver (called by the Hierarchy when it gets a timer)."""
        self._driver = run.driver
        for name in ("observe", "command", "wait_until"):
            setattr(run.driver, name, self.wrap(getattr(run.driver, name), "driver"))
        run._sense = self.wrap(run._sense, "sense")
        run._period = self.wrap(run._period, "top")
        run._bottom = self.wrap(run._bottom, "bottom")
        run._replan = self.wrap(run._replan, "top")
        log = run.log
        if log is not None:
            for name in ("write", "write_encoded", "write_robot", "write_robots", "flush"):
                if callable(getattr(log, name, None)):
                    setattr(log, name, self.wrap(getattr(log, name), "log"))

    def observer_hook(self, observer: Any, hook: Callable[..., Any]) -> Callable[..., Any]:
        """An observer's hook timed under its stage (its class's ``timing_stage``: ``"log"`` or
        ``"monitors"``)."""
        return self.wrap(hook, getattr(observer, "timing_stage", "monitors"))

    def instrument_stacks(self, stacks: Any) -> None:
        """Wrap each robot stack's middle-layer (x_m, MPC) and bottom-layer (reference, tracker) calls."""
        for s in stacks.values():
            s.advance_model = self.wrap(s.advance_model, "middle")
            s.solve = self.wrap(s.solve, "middle")
            s.control = self.wrap(s.control, "bottom")

    def finish(self, wall: float, *, thread_cpu: float | None = None) -> None:
        """The loop's wall time ``wall`` [s] (and its thread's CPU time ``thread_cpu`` [s], the total of a
        ``"thread"`` clock): split the physics out of the driver and the rest into ``other``. :attr:`wall`
        is the total in this timer's clock."""
        if self.clock == "thread" and thread_cpu is None:
            raise ValueError("a 'thread' LoopTimer needs the loop's thread CPU time (`thread_cpu`)")
        self.wall = float(wall if self.clock == "wall" else thread_cpu)  # type: ignore[arg-type]
        self.seconds = dict(self._acc)
        physics = 0.0
        data = getattr(self._driver, "data", None)
        if self.clock == "thread":
            physics = float(self.physics_s or 0.0)
        elif data is not None:
            try:
                import mujoco

                physics = float(data.timer[int(mujoco.mjtTimer.mjTIMER_STEP)].duration)
            except Exception:  # not a MuJoCo MjData: no physics split
                physics = 0.0
        physics = min(physics, self.seconds["driver"])
        self.seconds["physics"] = physics
        self.seconds["driver"] -= physics
        self.seconds["other"] = max(0.0, self.wall - sum(v for k, v in self.seconds.items() if k != "other"))

    def fractions(self) -> dict[str, float]:
        """stage → its share of the loop's wall time (the shares add up to 1 within rounding)."""
        if self.wall <= 0:
            return dict.fromkeys(STAGES, 0.0)
        return {k: self.seconds[k] / self.wall for k in STAGES}
