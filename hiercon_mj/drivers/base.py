"""The one interface under the hierarchy: :class:`Driver`.

Three faces implement it — :class:`~hiercon_mj.drivers.mujoco.MujocoDriver` (physics),
:class:`~hiercon_mj.drivers.ideal.IdealDriver` (exact unicycle) and
:class:`~hiercon_mj.drivers.lab.LabDriver` (Elisa-3 radio + motion capture) — and the hierarchy never knows
which one it has. Every driver passes ``tests/test_driver_conformance.py``.

Conventions (all drivers):

* Positions in metres in the workspace frame, headings in radians in (-π, π], time in seconds of the
  driver's clock (simulated time for simulators, wall-clock seconds since :meth:`Driver.reset` for the lab).
* Wheel speeds are linear rim speeds in m/s, ``(left, right)``; positive drives the robot forward.
* Robots are addressed by name (``str``), in the order of :attr:`Driver.robot_names`.

Call order, as the run-time loop uses it::

    with driver:                              # __exit__ calls close(): robots stopped, files closed
        obs = driver.reset(poses=..., seed=0) # once, before anything else; t = 0
        while running:
            obs = driver.observe()            # every observation period (latest data, never blocks)
            driver.command({...})             # every command period; holds until the next command
            driver.wait_until(t + dt)         # sim: steps physics to t + dt; lab: sleeps on the wall clock
"""

from __future__ import annotations

import abc
import dataclasses
import itertools
import math
from collections.abc import Mapping
from typing import Self

import numpy as np

from hiercon_mj.errors import RateError
from hiercon_mj.wheels import WheelSpeeds

__all__ = ["Driver", "Observation", "RobotObservation", "WheelSpeeds", "check_rates", "wrap_angle"]


@dataclasses.dataclass(frozen=True)
class RobotObservation:
    """What a driver knows about one robot at one instant.

    Attributes:
        pose: ``(3,)`` = (x [m], y [m], θ [rad]) from the pose source (mocap or its simulated twin), or
            ``None`` while the pose source has no valid sample (dropout).
        pose_time: time [s] the pose sample was taken (may lag ``Observation.t`` by latency).
        odometry: ``(3,)`` = (x, y, θ) integrated on the robot from its measured wheel speeds, in the
            workspace frame, starting from the pose given at :meth:`Driver.reset`.
        wheel_speeds: ``(2,)`` = measured (left, right) rim speeds [m/s].
        health: named flags, ``True`` = fine: at least ``"link"`` (commands are reaching the robot) and
            ``"pose"`` (pose source tracking); drivers may add more (``"battery"``...).
        battery: state of charge in [0, 1] where known, else ``None``.
    """

    pose: np.ndarray | None
    pose_time: float
    odometry: np.ndarray
    wheel_speeds: np.ndarray
    health: Mapping[str, bool]
    battery: float | None = None

    @classmethod
    def make(cls, pose: np.ndarray | None, pose_time: float, odometry: np.ndarray, wheel_speeds: np.ndarray,
             health: Mapping[str, bool], battery: float | None = None) -> RobotObservation:
        """The object the constructor builds, without the frozen dataclass's per-field ``object.__setattr__``
        (a third of a driver's ``observe`` per robot and tick); the fields are taken as given, unchecked."""
        obj = object.__new__(cls)
        d = obj.__dict__
        d["pose"] = pose
        d["pose_time"] = pose_time
        d["odometry"] = odometry
        d["wheel_speeds"] = wheel_speeds
        d["health"] = health
        d["battery"] = battery
        return obj


@dataclasses.dataclass(frozen=True)
class Observation:
    """A snapshot of the whole team at driver time ``t`` [s]; ``robots`` is keyed by robot name."""

    t: float
    robots: Mapping[str, RobotObservation]


class Driver(abc.ABC):
    """Abstract base of every driver. See the module docstring for units and call order.

    Subclasses set :attr:`robot_names`, :attr:`observation_period` and :attr:`command_period` in
    ``__init__`` and call :func:`check_rates` there, so inconsistent rates fail at start-up.

    Required: :meth:`reset`, :meth:`observe`, :meth:`command`, :meth:`wait_until`, :attr:`time`.
    Optional, with defaults: :meth:`true_pose` (``None``: no ground truth), :attr:`physics_period`
    (``None``: no integration step), :meth:`stop` (zero speeds), :meth:`close` (:meth:`stop`). Check a new
    driver with :func:`hiercon_mj.drivers.check.check_driver`; register it with
    :func:`hiercon_mj.drivers.registry.register_driver`.
    """

    #: Robot names, in a fixed order.
    robot_names: tuple[str, ...]
    #: Seconds between fresh observations (the pose source's period).
    observation_period: float
    #: Seconds between commands the driver accepts (a faster caller is resampled by the driver).
    command_period: float

    @abc.abstractmethod
    def reset(
        self, *, poses: Mapping[str, tuple[float, float, float]], seed: int | None = None
    ) -> Observation:
        """Place the robots at ``poses`` (x [m], y [m], θ [rad]) with zero speed; time restarts at 0.

        Called once before any other call (and again to start a new episode). ``seed`` seeds every
        random process of the driver (noise, dropouts); the same seed gives the same run, bit for bit.
        For the lab driver the poses are where the robots are expected to be: it checks them against
        mocap and raises :class:`~hiercon_mj.errors.DriverError` if a robot is elsewhere.
        """

    @abc.abstractmethod
    def observe(self) -> Observation:
        """The latest observation of every robot; never blocks and never advances time."""

    @abc.abstractmethod
    def command(self, wheel_speeds: Mapping[str, WheelSpeeds]) -> None:
        """Set the wheel speed set-points [m/s]; they hold until the next call.

        Robots missing from the mapping keep their previous command. Speeds beyond the robot's limit are
        saturated by the driver (as the radio byte would). Raises ``KeyError`` for an unknown robot name.
        """

    @abc.abstractmethod
    def wait_until(self, t: float) -> None:
        """Advance to driver time ``t`` [s]: simulators step physics, the lab driver sleeps.

        ``t`` earlier than :attr:`time` is a no-op.
        """

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Current driver time [s]."""

    # -- optional members: drivers override these when they can; the defaults are documented -------------
    def true_pose(self, name: str) -> np.ndarray | None:
        """Ground truth ``(3,)`` = (x [m], y [m], θ [rad] in (-π, π]) of robot ``name`` now, or ``None``.

        Default ``None``: the driver has no ground truth (the lab). A driver returns either an array for
        every robot at every time after :meth:`reset`, or ``None`` always; the runtime asks once and, on
        ``None``, uses the estimate as the plant's position. Simulators override it (MuJoCo's body pose,
        the ideal model's exact state). Raises ``KeyError`` for an unknown robot name when overridden.
        """
        return None

    @property
    def physics_period(self) -> float | None:
        """The simulator's integration step [s], or ``None`` (default) when there is none (the lab).

        The runtime checks the layers' periods against it (each a whole multiple of the one below);
        ``None`` makes it use the experiment's ``sim.timestep`` instead.
        """
        return None

    def stop(self) -> None:
        """Command zero speed to every robot (safe state). Drivers may repeat it for reliability."""
        self.command({name: WheelSpeeds(0.0, 0.0) for name in self.robot_names})

    def close(self) -> None:
        """Stop the robots and release resources. Idempotent."""
        self.stop()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_rates(**periods: float) -> dict[str, int]:
    """Check that each period is a whole multiple of the previous one (pass them fastest first).

    Example: ``check_rates(physics=0.001, observation=0.01, command=0.05)`` returns the ratios
    ``{"observation": 10, "command": 5}``.

    Raises:
        RateError: a period is not positive, or not a whole multiple (within 1e-9 relative) of the one
            before it; the message names both periods and their values.
    """
    items = list(periods.items())
    ratios: dict[str, int] = {}
    for name, value in items:
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise RateError(f"period `{name}` must be a positive number of seconds, got {value!r}")
    for (fast_name, fast), (slow_name, slow) in itertools.pairwise(items):
        ratio = slow / fast
        k = round(ratio)
        if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
            raise RateError(
                f"period `{slow_name}` = {slow!r} s is not a whole multiple of `{fast_name}` = {fast!r} s "
                f"(ratio {ratio:.6g})"
            )
        ratios[slow_name] = k
    return ratios


def wrap_angle(theta: float | np.ndarray) -> float | np.ndarray:
    """Wrap angle(s) [rad] into (-π, π]; a float stays a float, an array stays an array."""
    if isinstance(theta, float | int):  # hot path (estimators, every tick): plain float arithmetic
        return math.pi - ((math.pi - float(theta)) % _TWO_PI)
    wrapped = np.pi - np.mod(np.pi - np.asarray(theta, dtype=float), 2.0 * np.pi)
    return wrapped if np.ndim(wrapped) else float(wrapped)


_TWO_PI = 2.0 * math.pi
