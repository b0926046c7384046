"""The ideal face of :class:`~hiercon_mj.drivers.base.Driver`: exact, noise-free kinematic unicycles.

Each robot is a differential drive with wheel base L: wheel speeds → ``(v, ω)`` (the inverse wheel map)
→ the unicycle ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω``, integrated in closed form (a circular arc, or a
straight line when ω = 0) over each integration step: under the held command the solution is exact up to
floating point. Commands are saturated per wheel at ``wheel_speed_max`` (as the radio byte would) and take
effect at the next command tick (multiples of ``command_period``; at once when called on a tick, which is
how the run-time loop calls it). Observations refresh at every observation tick: pose = the true pose,
odometry = the true pose too (nothing slips), wheel speeds = the applied ones, health all ``True``.
Nothing is random, so ``seed`` has no effect and every run is bit-for-bit repeatable.

Time is kept as an integer count of integration steps, so it never drifts.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np

from hiercon_mj.drivers.base import Driver, Observation, RobotObservation, WheelSpeeds, check_rates, wrap_angle
from hiercon_mj.errors import DriverError

_TOL = 1e-9


def arc_step(x: float, y: float, theta: float, v: float, omega: float, dt: float) -> tuple[float, float, float]:
    """Exact unicycle pose after ``dt`` [s] at constant ``v`` [m/s], ``omega`` [rad/s] (heading unwrapped)."""
    dth = omega * dt
    if abs(dth) < 1e-6:
        # series of sin(Δθ)/Δθ and (1 - cos Δθ)/Δθ, exact to < 1e-19 relative at |Δθ| < 1e-6
        c1 = 1.0 - dth * dth / 6.0
        c2 = 0.5 * dth * (1.0 - dth * dth / 12.0)
        ds = v * dt
        ct, st = math.cos(theta), math.sin(theta)
        return x + ds * (c1 * ct - c2 * st), y + ds * (c1 * st + c2 * ct), theta + dth
    r = v / omega
    th1 = theta + dth
    return x + r * (math.sin(th1) - math.sin(theta)), y - r * (math.cos(th1) - math.cos(theta)), th1


class IdealDriver(Driver):
    """Exact unicycles behind the :class:`Driver` interface (see the module docstring).

    Args:
        robot_names: names of the robots, in order (unique, non-empty).
        wheel_base: distance L between the wheels [m].
        wheel_speed_max: per-wheel speed limit [m/s].
        observation_period: seconds between fresh observations (a whole multiple of integration_step).
        command_period: seconds between command ticks (a whole multiple of integration_step).
        integration_step: the clock's resolution [s] (the closed form is exact at any step).

    Raises:
        RateError: a period is not a whole multiple of ``integration_step``.
        ValueError: empty or duplicate robot names, non-positive wheel base or speed limit.
    """

    def __init__(
        self,
        robot_names: Sequence[str],
        *,
        wheel_base: float = 0.041,
        wheel_speed_max: float = 0.6,
        observation_period: float = 0.01,
        command_period: float = 0.01,
        integration_step: float = 0.001,
    ) -> None:
        names = tuple(robot_names)
        if not names:
            raise ValueError("`robot_names` must name at least one robot, got none")
        if len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"`robot_names` must be unique non-empty strings, got {names!r}")
        for name, value in (("wheel_base", wheel_base), ("wheel_speed_max", wheel_speed_max)):
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be a positive number, got {value!r}")
        obs_ratio = check_rates(integration_step=integration_step, observation_period=observation_period)
        cmd_ratio = check_rates(integration_step=integration_step, command_period=command_period)
        self.robot_names = names
        self.wheel_base = float(wheel_base)
        self.wheel_speed_max = float(wheel_speed_max)
        self.integration_step = float(integration_step)
        self.observation_period = float(observation_period)
        self.command_period = float(command_period)
        self._obs_every = obs_ratio["observation_period"]
        self._cmd_every = cmd_ratio["command_period"]
        self._n = 0
        self._pose: dict[str, list[float]] = {}
        self._pending: dict[str, tuple[float, float]] = {}
        self._applied: dict[str, tuple[float, float]] = {}
        self._obs: Observation | None = None
        self._closed = False

    # -- Driver -----------------------------------------------------------------------------------------
    def reset(self, *, poses: Mapping[str, tuple[float, float, float]], seed: int | None = None) -> Observation:
        """Place every robot at ``poses[name] = (x [m], y [m], θ [rad])`` at rest; time restarts at 0.

        Raises:
            DriverError: a robot without a pose, a pose for an unknown robot, or a pose that is not three
                finite numbers.
        """
        missing = [n for n in self.robot_names if n not in poses]
        unknown = [n for n in poses if n not in self.robot_names]
        if missing or unknown:
            raise DriverError(f"reset poses must name exactly the robots {list(self.robot_names)}; "
                              f"missing {missing}, unknown {unknown}")
        self._pose = {}
        for name in self.robot_names:
            p = np.asarray(poses[name], dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise DriverError(f"pose of robot {name!r} must be three finite numbers (x, y, θ), got {poses[name]!r}")
            self._pose[name] = [float(p[0]), float(p[1]), float(wrap_angle(float(p[2])))]
        self._n = 0
        self._pending = {n: (0.0, 0.0) for n in self.robot_names}
        self._applied = dict(self._pending)
        self._closed = False
        return self._sample()

    def observe(self) -> Observation:
        """The observation taken at the latest observation tick.

        Raises:
            DriverError: before :meth:`reset`.
        """
        if self._obs is None:
            raise DriverError("IdealDriver.observe called before reset()")
        return self._obs

    def command(self, wheel_speeds: Mapping[str, WheelSpeeds]) -> None:
        """Set wheel speed set-points [m/s] (saturated per wheel), effective from the next command tick.

        Raises:
            KeyError: an unknown robot name.
            ValueError: a non-finite wheel speed.
            DriverError: before :meth:`reset`.
        """
        if not self._pose:
            raise DriverError("IdealDriver.command called before reset()")
        lim = self.wheel_speed_max
        for name, ws in wheel_speeds.items():
            if name not in self._pending:
                raise KeyError(f"unknown robot {name!r}; known: {list(self.robot_names)}")
            left, right = float(ws.left), float(ws.right)
            if not (math.isfinite(left) and math.isfinite(right)):
                raise ValueError(f"wheel speeds of robot {name!r} must be finite, got {ws!r}")
            self._pending[name] = (min(max(left, -lim), lim), min(max(right, -lim), lim))
        if self._n % self._cmd_every == 0:
            self._applied.update(self._pending)

    def wait_until(self, t: float) -> None:
        """Integrate to the first integration tick at or after ``t`` [s] (no-op for ``t <= time``).

        Raises:
            DriverError: before :meth:`reset`.
        """
        if not self._pose:
            raise DriverError("IdealDriver.wait_until called before reset()")
        h = self.integration_step
        n_target = math.ceil(t / h - _TOL)
        L = self.wheel_base
        while self._n < n_target:
            for name, (left, right) in self._applied.items():
                v = 0.5 * (left + right)
                w = (right - left) / L
                p = self._pose[name]
                p[0], p[1], p[2] = arc_step(p[0], p[1], p[2], v, w, h)
            self._n += 1
            if self._n % self._cmd_every == 0:
                self._applied.update(self._pending)
            if self._n % self._obs_every == 0:
                self._sample()

    @property
    def time(self) -> float:
        """Driver time [s] (integer steps × integration_step)."""
        return self._n * self.integration_step

    def stop(self) -> None:
        """Zero speed for every robot, at once (the ideal plant has no latency)."""
        if self._pose:
            zero = {n: (0.0, 0.0) for n in self.robot_names}
            self._pending.update(zero)
            self._applied.update(zero)

    def close(self) -> None:
        """Stop the robots. Idempotent."""
        self.stop()
        self._closed = True

    # -- extras -----------------------------------------------------------------------------------------
    @property
    def physics_period(self) -> float:
        """The clock's resolution [s] (``integration_step``): the layers' periods are checked against it."""
        return self.integration_step

    def true_pose(self, name: str) -> np.ndarray:
        """The pose ``(3,)`` = (x, y, θ ∈ (-π, π]) of robot ``name`` right now (between observation ticks too)."""
        p = self._pose[name]
        return np.array([p[0], p[1], wrap_angle(p[2])])

    def set_pose(self, name: str, pose: tuple[float, float, float]) -> None:
        """Teleport robot ``name`` to (x [m], y [m], θ [rad]) (forced-deviation tests; the MuJoCo driver has
        the same member). The next observation sees it; the wheels keep their commanded speeds.

        Raises:
            KeyError: an unknown robot (named).
        """
        if name not in self._pose:
            raise KeyError(f"unknown robot {name!r}; robots: {', '.join(self.robot_names)}")
        if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
            raise ValueError(f"`pose` must be 3 finite numbers (x, y, theta), got {pose!r}")
        self._pose[name] = [float(pose[0]), float(pose[1]), float(wrap_angle(float(pose[2])))]
        self._sample()

    def _sample(self) -> Observation:
        t = self.time
        robots = {}
        for name in self.robot_names:
            p = self._pose[name]
            p[2] = float(wrap_angle(p[2]))
            pose = np.array(p)
            left, right = self._applied[name]
            robots[name] = RobotObservation(
                pose=pose, pose_time=t, odometry=pose.copy(), wheel_speeds=np.array([left, right]),
                health={"link": True, "pose": True}, battery=None,
            )
        self._obs = Observation(t=t, robots=robots)
        return self._obs
