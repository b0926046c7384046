"""A simulated team stepped in real time, shared by the emulated base station and the NatNet emulator.

:class:`RealTimePlant` owns a driver (normally a :class:`~hiercon_mj.drivers.mujoco.MujocoDriver`) and a
thread that advances its time to the wall clock (times ``real_time_factor``), so devices that talk to the
lab driver on the wall clock see robots that move at the right speed. All access goes through one lock:
the driver itself is not thread-safe.

It also plays the robots' firmware bookkeeping the radio reports: integrated wheel distances [m] from
the measured wheel speeds, and the on-board odometry in the robot's own frame (zero at the last
:meth:`reset` or :meth:`reset_odometry`, as after the firmware's ``resetOdometry()``), with θ
accumulated without wrapping, as the firmware's ``theta = (rightDist - leftDist) / WHEEL_DIST`` is.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping

import numpy as np

from hiercon_mj.drivers.base import Driver, Observation, WheelSpeeds
from hiercon_mj.drivers.estimator import odometry_increment
from hiercon_mj.worker import Worker

__all__ = ["RealTimePlant", "VirtualClock"]


class VirtualClock:
    """A clock that only moves when told to: lock-step emulation (deterministic, faster than real time).

    Call it for the time [s]; :meth:`advance_to` moves it forward (never back).
    """

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def __call__(self) -> float:
        return self._t

    def advance_to(self, t: float) -> None:
        """Set the time to ``t`` [s] if that is later than now."""
        self._t = max(self._t, float(t))


class RealTimePlant:
    """Steps ``driver`` to ``(wall time since start) × real_time_factor`` every ``step`` seconds.

    Args:
        driver: the simulated team (any :class:`Driver`; owned by the plant from now on).
        real_time_factor: simulated seconds per wall second.
        step: wall seconds between advances (the emulated devices see state at this granularity).
        clock: the clock the simulation follows (wall clock, or a :class:`VirtualClock` for lock-step).
    """

    def __init__(
        self,
        driver: Driver,
        *,
        real_time_factor: float = 1.0,
        step: float = 0.002,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not real_time_factor > 0:
            raise ValueError(f"`real_time_factor` must be positive, got {real_time_factor!r}")
        self.driver = driver
        self.real_time_factor = float(real_time_factor)
        self.step = float(step)
        self.clock = clock
        self.lock = threading.RLock()
        self.robot_names = tuple(driver.robot_names)
        self._wall0 = self.clock()
        self._sim0 = driver.time
        self._obs = driver.observe()
        self._odom0 = {n: self._obs.robots[n].odometry.copy() for n in self.robot_names}
        self._wheel_m = {n: np.zeros(2) for n in self.robot_names}
        self._theta = dict.fromkeys(self.robot_names, 0.0)  # firmware θ since its reset, never wrapped
        self._last_command: dict[str, WheelSpeeds] = {n: WheelSpeeds(0.0, 0.0) for n in self.robot_names}
        self.lag = 0.0  # how far the simulation is behind the wall clock [s] (slow machine)
        self._worker = Worker(self._run, name="sim-plant")
        self._running = self._worker.keep_running

    # ------------------------------------------------------------------ control
    def reset(self, poses: Mapping[str, tuple[float, float, float]], seed: int | None = None) -> None:
        """Place the robots (the lab's 'person putting robots down'), zero speeds, odometry reset."""
        with self.lock:
            self._obs = self.driver.reset(poses=poses, seed=seed)
            self._wall0 = self.clock()
            self._sim0 = self.driver.time
            self._odom0 = {n: self._obs.robots[n].odometry.copy() for n in self.robot_names}
            self._wheel_m = {n: np.zeros(2) for n in self.robot_names}
            self._theta = dict.fromkeys(self.robot_names, 0.0)
            self._last_command = {n: WheelSpeeds(0.0, 0.0) for n in self.robot_names}

    def reset_odometry(self, name: str) -> None:
        """The firmware's ``resetOdometry()`` for robot ``name``: odometry and wheel distances to zero."""
        with self.lock:
            self._odom0[name] = self._obs.robots[name].odometry.copy()
            self._wheel_m[name] = np.zeros(2)
            self._theta[name] = 0.0

    def command(self, name: str, speeds: WheelSpeeds) -> None:
        """Set the wheel set-points of robot ``name`` [m/s] (what its firmware received)."""
        with self.lock:
            self.driver.command({name: speeds})
            self._last_command[name] = speeds

    def last_command(self, name: str) -> WheelSpeeds:
        """The last set-points robot ``name`` received [m/s]."""
        with self.lock:
            return self._last_command[name]

    def observation(self) -> Observation:
        """The driver's latest observation (taken after the last advance)."""
        with self.lock:
            return self._obs

    def firmware_odometry(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Robot ``name``'s on-board view: odometry ``(3,)`` (x, y [m], θ [rad], θ not wrapped) in its own
        frame (zero at reset) and integrated wheel distances ``(2,)`` (left, right) [m]."""
        with self.lock:
            odom = odometry_increment(self._odom0[name], self._obs.robots[name].odometry)
            odom[2] = self._theta[name]
            return odom, self._wheel_m[name].copy()

    def true_pose(self, name: str) -> np.ndarray | None:
        """Ground truth (x, y, θ) when the driver offers it (MuJoCo), else ``None``."""
        with self.lock:
            pose = self.driver.true_pose(name)
            return None if pose is None else np.asarray(pose, dtype=float)

    def advance(self) -> None:
        """Advance the simulation to the clock (the thread, or the lock-step stepper, calls this)."""
        with self.lock:
            target = self._sim0 + (self.clock() - self._wall0) * self.real_time_factor
            t_before = self.driver.time
            if target <= t_before:
                return
            self.driver.wait_until(target)
            obs = self.driver.observe()
            dt = self.driver.time - t_before
            for n in self.robot_names:
                self._wheel_m[n] += np.asarray(obs.robots[n].wheel_speeds, dtype=float) * dt
                d = float(obs.robots[n].odometry[2] - self._obs.robots[n].odometry[2])
                self._theta[n] += math.remainder(d, math.tau)  # the odometry's wrapped θ, accumulated
            self._obs = obs
            self.lag = max(0.0, target - self.driver.time)

    # ------------------------------------------------------------------- thread
    def start(self) -> None:
        """Start the real-time thread (idempotent)."""
        self._worker.start()

    def _run(self) -> None:
        while self._running.is_set():
            self.advance()
            time.sleep(self.step)

    def close(self) -> None:
        """Stop the thread and close the driver. Idempotent."""
        self._worker.stop(timeout=1.0)
        with self.lock:
            self.driver.close()
