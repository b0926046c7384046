"""Safety watchdog of the lab driver: stop every robot when something is wrong, and say why.

The :class:`Watchdog` runs its own thread (so it acts even when the control loop is stuck) and every
``period`` seconds asks a probe for the current facts: when the control loop last called the driver,
when each robot was last seen by mocap and last answered the radio, where it is. It trips on the first
of:

* ``loop``: no driver call for ``loop_timeout`` seconds (the control loop stalled);
* ``mocap``: a robot without a valid mocap pose for ``mocap_timeout`` seconds;
* ``radio``: a robot that has not acknowledged a packet for ``link_timeout`` seconds;
* ``workspace``: a robot farther than ``workspace_margin`` outside the workspace;
* ``contract``: a contract breach reported with :meth:`Watchdog.report_breach` whose name is in
  ``fatal_contracts`` (``"*"`` = every contract).

Tripping is latched: the stop action runs at once (the lab driver latches zero speeds, which the transfer
thread then repeats every radio period), the :class:`SafetyEvent` is kept in :attr:`Watchdog.events`
and logged on the ``hiercon_mj.lab`` logger at ERROR level.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping

from hiercon_mj.config import field
from hiercon_mj.errors import DriverError

__all__ = ["RobotProbe", "SafetyConfig", "SafetyEvent", "SafetyProbe", "SafetyStopError", "Watchdog"]

log = logging.getLogger("hiercon_mj.lab")


class SafetyStopError(DriverError):
    """The watchdog stopped the robots; the message says why. Raised by the lab driver's calls."""

    def __init__(self, event: SafetyEvent) -> None:
        super().__init__(f"safety stop: {event.message}")
        self.event = event


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Watchdog limits (seconds unless noted)."""

    period: float = field(0.02, doc="watchdog check period [s]")
    loop_timeout: float = field(0.5, doc="stop when the control loop has not called the driver for this long [s]")
    mocap_timeout: float = field(0.3, doc="stop when a robot has no valid mocap pose for this long [s]")
    link_timeout: float = field(0.5, doc="stop when a robot has not acknowledged a radio packet for this long [s]")
    workspace_margin: float = field(0.05, doc="stop when a robot is farther than this outside the workspace [m]")
    fatal_contracts: tuple[str, ...] = field((), doc="contract names whose breach stops the robots ('*' = all)")
    stop_repeats: int = field(10, doc="zero-speed packets each robot must have been sent when stop() returns")
    min_ack_ratio: float = field(0.8, doc="`hiercon lab check` fails a robot whose radio ack ratio is below this")

    def __post_init__(self) -> None:
        for name in ("period", "loop_timeout", "mocap_timeout", "link_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a positive number of seconds, got {v!r}")
        if not (isinstance(self.workspace_margin, int | float) and self.workspace_margin >= 0):
            raise ValueError(f"`workspace_margin` must be ≥ 0 m, got {self.workspace_margin!r}")
        if not (isinstance(self.min_ack_ratio, int | float) and 0.0 <= self.min_ack_ratio <= 1.0):
            raise ValueError(f"`min_ack_ratio` must be in [0, 1], got {self.min_ack_ratio!r}")
        if not (isinstance(self.stop_repeats, int) and self.stop_repeats >= 1):
            raise ValueError(f"`stop_repeats` must be an integer ≥ 1, got {self.stop_repeats!r}")


@dataclasses.dataclass(frozen=True)
class SafetyEvent:
    """Why the robots were stopped: ``kind`` in {loop, mocap, radio, workspace, contract, exception,
    interrupt}, the robot concerned (or ``None``), the time [s, watchdog clock] and a sentence."""

    kind: str
    message: str
    time: float
    robot: str | None = None


@dataclasses.dataclass(frozen=True)
class RobotProbe:
    """Facts about one robot: last valid mocap time, last ack time [s, watchdog clock], position."""

    label: str  # e.g. "r1 (address 3656, rigid body 1)"
    last_pose_time: float | None
    last_ack_time: float | None
    position: tuple[float, float] | None
    may_be_moving: bool = False  # the robot may still run a non-zero speed it received (no ack of a stop)


@dataclasses.dataclass(frozen=True)
class SafetyProbe:
    """Everything the watchdog checks, gathered at one instant."""

    last_call_time: float
    robots: Mapping[str, RobotProbe]
    armed_time: float


class Watchdog:
    """Checks :class:`SafetyProbe` facts every ``config.period`` in a thread; trips once, latched.

    Args:
        config: limits.
        probe: returns the current facts (called from the watchdog thread; must not block).
        stop: the stop action, called once with the event when the watchdog trips.
        outside: ``outside(xy, margin) -> bool``: whether a position is beyond the workspace by more than
            ``margin`` (``None`` = no workspace check).
        clock: monotonic clock [s], the same one the probe's times use.
    """

    def __init__(
        self,
        config: SafetyConfig,
        *,
        probe: Callable[[], SafetyProbe],
        stop: Callable[[SafetyEvent], None],
        outside: Callable[[tuple[float, float], float], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.probe = probe
        self.stop_action = stop
        self.outside = outside
        self.clock = clock
        self.events: list[SafetyEvent] = []
        self._tripped: SafetyEvent | None = None
        self._lock = threading.Lock()
        self._breach: SafetyEvent | None = None
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self.armed = True  # checks run only while armed (the lab driver disarms it during reset)

    @property
    def tripped(self) -> SafetyEvent | None:
        """The event that stopped the robots, or ``None``."""
        return self._tripped

    def report_breach(self, contract: str, detail: str = "") -> bool:
        """A contract was breached; trips (returns True) if ``contract`` is configured as fatal."""
        fatal = self.config.fatal_contracts
        if "*" not in fatal and contract not in fatal:
            return False
        msg = f"contract {contract!r} breached" + (f": {detail}" if detail else "") + " (configured as fatal)"
        self.trip(SafetyEvent("contract", msg, self.clock()))
        return True

    def check(self) -> SafetyEvent | None:
        """Evaluate every condition once; trips and returns the event on the first violation."""
        if self._tripped is not None:
            return self._tripped
        if not self.armed:
            return None
        c = self.config
        p = self.probe()
        now = self.clock()
        event: SafetyEvent | None = None
        if now - p.last_call_time > c.loop_timeout:
            event = SafetyEvent(
                "loop", f"control loop stalled: no driver call for {now - p.last_call_time:.2f} s "
                f"(limit {c.loop_timeout:g} s)", now,
            )  # fmt: skip
        for name, r in p.robots.items():
            if event is not None:
                break
            since = r.last_pose_time if r.last_pose_time is not None else p.armed_time
            if now - since > c.mocap_timeout:
                event = SafetyEvent(
                    "mocap", f"mocap lost robot {r.label} for {now - since:.2f} s (limit {c.mocap_timeout:g} s)",
                    now, name,
                )  # fmt: skip
                break
            since = r.last_ack_time if r.last_ack_time is not None else p.armed_time
            if now - since > c.link_timeout:
                moving = (
                    ": it MAY STILL BE MOVING at its last speed (the firmware has no command timeout); zero "
                    "speeds are repeated until it answers — catch it or switch it off"
                    if r.may_be_moving else ""
                )
                event = SafetyEvent(
                    "radio", f"robot {r.label} not answering the radio for {now - since:.2f} s "
                    f"(limit {c.link_timeout:g} s){moving}", now, name,
                )  # fmt: skip
                break
            if self.outside is not None and r.position is not None and self.outside(r.position, c.workspace_margin):
                x, y = r.position
                event = SafetyEvent(
                    "workspace", f"robot {r.label} left the workspace at ({x:.3f}, {y:.3f}) m "
                    f"(margin {c.workspace_margin:g} m)", now, name,
                )  # fmt: skip
        if event is not None:
            self.trip(event)
        return event

    def trip(self, event: SafetyEvent) -> None:
        """Stop the robots now (once) and record ``event``; later trips are recorded, not re-run."""
        with self._lock:
            first = self._tripped is None
            if first:
                self._tripped = event
            self.events.append(event)
        if first:
            log.error("safety stop (%s): %s", event.kind, event.message)
            self.stop_action(event)

    def start(self) -> None:
        """Start the watchdog thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="hiercon-watchdog", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while self._running.is_set():
            try:
                self.check()
            except Exception as exc:  # a broken probe must stop the robots, not kill the watchdog silently
                self.trip(SafetyEvent("exception", f"watchdog probe failed: {exc!r}", self.clock()))
            time.sleep(self.config.period)

    def close(self) -> None:
        """Stop the watchdog thread. Idempotent."""
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
