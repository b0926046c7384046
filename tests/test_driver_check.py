"""``check_driver`` accepts a correct toy driver and rejects broken ones with a message saying what is wrong."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pytest

from hiercon_mj.drivers.base import Driver, Observation, RobotObservation
from hiercon_mj.drivers.check import DriverCheckError, check_driver
from hiercon_mj.wheels import WheelSpeeds

NAMES = ("a", "b")
POSES = {"a": (0.2, 0.2, 0.0), "b": (0.6, 0.2, math.pi / 2)}


class ToyDriver(Driver):
    """Exact unicycles (wheel base 0.04 m) on a 10 ms clock; ``bug`` plants one contract violation."""

    def __init__(self, names: Sequence[str], bug: str = "") -> None:
        self.robot_names = tuple(names)
        self.observation_period = 0.01
        self.command_period = 0.01
        self.bug = bug
        self._t = 0.0
        self._pose: dict[str, np.ndarray] = {}
        self._cmd: dict[str, WheelSpeeds] = {}
        self._rng = np.random.default_rng()
        self.closed = 0

    @property
    def time(self) -> float:
        return self._t

    @property
    def physics_period(self) -> float | None:
        return 0.003 if self.bug == "physics" else 0.001

    def reset(self, *, poses: Mapping[str, tuple[float, float, float]], seed: int | None = None) -> Observation:
        self._t = 0.0 if self.bug != "reset-time" else 0.5
        self._rng = np.random.default_rng(None if self.bug == "unseeded" else seed)
        self._pose = {n: np.array(poses[n], dtype=float) for n in self.robot_names}
        self._cmd = {n: WheelSpeeds(0.0, 0.0) for n in self.robot_names}
        return self._snapshot()

    def observe(self) -> Observation:
        if self.bug == "observe-advances":
            self._t += 0.01
        return self._snapshot()

    def _snapshot(self) -> Observation:
        robots = {}
        for n in self.robot_names:
            p = self._pose[n].copy()
            if self.bug == "unseeded":
                p[:2] += self._rng.normal(0.0, 1e-10, 2)
            c = self._cmd[n]
            exact = self._pose[n].copy()
            odom = exact if self.bug != "odometry-shape" else exact[:2]
            robots[n] = RobotObservation(pose=p, pose_time=self._t, odometry=odom,
                                         wheel_speeds=np.array([c.left, c.right]),
                                         health={"link": True, "pose": True})
        if self.bug == "order":
            robots = dict(reversed(robots.items()))
        return Observation(self._t, robots)

    def command(self, wheel_speeds: Mapping[str, WheelSpeeds]) -> None:
        for n, ws in wheel_speeds.items():
            if n not in self._pose and self.bug != "unknown-robot":
                raise KeyError(n)
            if not (math.isfinite(ws.left) and math.isfinite(ws.right)):
                raise ValueError(f"wheel speeds must be finite, got {ws}")
            if n in self._pose:
                self._cmd[n] = ws
        if self.bug == "forget-others":
            for n in self.robot_names:
                if n not in wheel_speeds:
                    self._cmd[n] = WheelSpeeds(0.0, 0.0)

    def wait_until(self, t: float) -> None:
        if self.bug == "backwards":
            self._t = t
            return
        while self._t < t - 1e-12:
            dt = 0.01
            for n, p in self._pose.items():
                c = self._cmd[n]
                v, w = 0.5 * (c.left + c.right), (c.right - c.left) / 0.04
                if self.bug == "units":
                    v *= 2.0
                p[0] += v * math.cos(p[2]) * dt
                p[1] += v * math.sin(p[2]) * dt
                p[2] = math.remainder(p[2] + (-w if self.bug == "clockwise" else w) * dt, 2 * math.pi)
            self._t = round(self._t + dt, 12)

    def true_pose(self, name: str) -> np.ndarray | None:
        if self.bug == "partial-truth" and name == "b":
            return None
        return self._pose[name].copy()

    def close(self) -> None:
        if self.bug == "close-twice" and self.closed:
            raise RuntimeError("already closed")
        self.closed += 1
        self.stop()


def test_the_correct_toy_driver_passes() -> None:
    drv = ToyDriver(NAMES)
    assert check_driver(drv, poses=POSES, rel_tol=1e-6, settle=0.01, pose_tol=1e-12)[-1] == "close"
    assert drv.closed == 2  # closed after the checks, then once more to check idempotence


@pytest.mark.parametrize(("bug", "message"), [
    ("observe-advances", r"observe\(\) must not advance time"),
    ("reset-time", r"after reset\(\) time must be 0\.0"),
    ("odometry-shape", r"robots\['a'\]\.odometry must have shape \(3,\), got \(2,\)"),
    ("order", r"Observation\.robots must list \['a', 'b'\] in that order"),
    ("physics", r"not a whole multiple of `physics_period`"),
    ("unknown-robot", r"unknown robot name must raise KeyError"),
    ("backwards", r"must be a no-op; time went from"),
    ("units", r"must move robot 'a' 0\.1 m along its heading .* it moved 0\.2 m"),
    ("clockwise", r"must turn robot 'a' counter-clockwise"),
    ("forget-others", r"robot 'b' was left out of a command and must keep 0\.1 m/s"),
    ("partial-truth", r"true_pose\(\) must return None for every robot or an array for every robot"),
    ("unseeded", r"two episodes with seed 0 .* gave different observations"),
    ("close-twice", r"close\(\) must be idempotent"),
])
def test_a_broken_driver_is_rejected_with_a_clear_message(bug: str, message: str) -> None:
    with pytest.raises(DriverCheckError, match=message) as info:
        check_driver(ToyDriver(NAMES, bug=bug), poses=POSES, rel_tol=1e-6, settle=0.01, pose_tol=1e-3)
    assert str(info.value).startswith("check_driver(ToyDriver): ")


def test_no_ground_truth_is_fine() -> None:
    class NoTruth(ToyDriver):
        def true_pose(self, name: str) -> np.ndarray | None:
            return super(ToyDriver, self).true_pose(name)  # the ABC's default: None

    assert "optional members" in check_driver(NoTruth(NAMES), poses=POSES, rel_tol=1e-6, settle=0.01)


def test_the_defaults_of_the_optional_members() -> None:
    class Minimal(ToyDriver):
        physics_period = Driver.physics_period  # the ABC's property
        true_pose = Driver.true_pose

    d = Minimal(NAMES)
    assert d.physics_period is None and d.true_pose("a") is None
