"""One conformance test over every driver (Gymnasium's env-checker idea, for the Driver ABC).

Each driver gets a :class:`DriverCase` in :data:`CASES`: a factory plus how closely it is expected to
follow the ideal kinematics. To add a driver (the lab driver, ...), append one case; hardware-only cases
carry ``marks=(pytest.mark.hardware,)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest

from hiercon_mj.drivers.base import Driver, Observation, WheelSpeeds
from hiercon_mj.planning.workspace import grid_workspace

NAMES = ("r1", "r2")
POSES = {"r1": (0.3, 0.3, 0.0), "r2": (0.7, 0.6, math.pi / 2)}


@dataclasses.dataclass(frozen=True)
class DriverCase:
    """How to build one driver and what to expect of it.

    Attributes:
        name: test id.
        make: ``make(robot_names) -> Driver`` (fresh driver, not yet reset).
        settle: time [s] a command needs to take full effect (latency + speed loop).
        rel_tol: relative tolerance of distances and angles against the unicycle prediction.
        pose_tol: how far the first observed pose may be from the reset pose [m, rad].
        time_tol: how far ``time`` may be from the requested time after ``wait_until`` [s].
        marks: pytest marks (``pytest.mark.hardware`` for real robots).
    """

    name: str
    make: Callable[[Sequence[str]], Driver]
    settle: float = 0.0
    rel_tol: float = 1e-6
    pose_tol: float = 1e-9
    time_tol: float = 1e-9
    marks: tuple[pytest.MarkDecorator, ...] = ()


def _ideal(names: Sequence[str]) -> Driver:
    from hiercon_mj.drivers.ideal import IdealDriver

    return IdealDriver(names, wheel_base=0.04)


def _mujoco(names: Sequence[str]) -> Driver:
    from hiercon_mj.drivers.mujoco import MujocoDriver

    return MujocoDriver(grid_workspace(4, 5), names)


def _lab_emulated(names: Sequence[str]) -> Driver:
    from hiercon_mj.drivers.emulators import emulated_lab
    from hiercon_mj.drivers.mujoco import MujocoDriver

    ws = grid_workspace(4, 5)
    return emulated_lab(MujocoDriver(ws, names), workspace=ws, robot_names=names, lockstep=True).driver


CASES: list[DriverCase] = [
    DriverCase("ideal", _ideal),
    DriverCase("mujoco", _mujoco, settle=0.25, rel_tol=0.05, pose_tol=1e-3),
    DriverCase("lab-emulated", _lab_emulated, settle=0.3, rel_tol=0.05, pose_tol=1e-3),
]


@pytest.fixture(params=[pytest.param(c, id=c.name, marks=c.marks) for c in CASES])
def case(request: pytest.FixtureRequest) -> DriverCase:
    return request.param


def _check_observation(obs: Observation, names: Sequence[str]) -> None:
    assert isinstance(obs.t, float)
    assert list(obs.robots) == list(names)
    for r in obs.robots.values():
        assert r.pose is None or (r.pose.shape == (3,) and np.isfinite(r.pose).all())
        assert r.odometry.shape == (3,) and np.isfinite(r.odometry).all()
        assert r.wheel_speeds.shape == (2,) and np.isfinite(r.wheel_speeds).all()
        assert isinstance(r.health["link"], bool) and isinstance(r.health["pose"], bool)
        assert r.pose is None or -math.pi < r.pose[2] <= math.pi
        assert r.battery is None or 0.0 <= r.battery <= 1.0
        assert r.pose_time <= obs.t + 1e-12


def test_reset_and_observe(case: DriverCase) -> None:
    with case.make(NAMES) as drv:
        assert tuple(drv.robot_names) == NAMES
        obs = drv.reset(poses=POSES, seed=3)
        _check_observation(obs, NAMES)
        assert obs.t == 0.0 and drv.time == 0.0
        for n in NAMES:
            np.testing.assert_allclose(obs.robots[n].pose, POSES[n], atol=case.pose_tol)
            np.testing.assert_allclose(obs.robots[n].odometry, POSES[n], atol=1e-9)
            np.testing.assert_allclose(obs.robots[n].wheel_speeds, 0.0, atol=1e-3)
        again = drv.observe()
        assert again.t == 0.0 and drv.time == 0.0  # observe never advances time


def test_time_advances_exactly(case: DriverCase) -> None:
    with case.make(NAMES) as drv:
        drv.reset(poses=POSES, seed=0)
        for t in (0.01, 0.25, 0.5, 1.0):
            drv.wait_until(t)
            assert drv.time == pytest.approx(t, abs=case.time_tol)
            assert drv.observe().t == pytest.approx(t, abs=case.time_tol)
        drv.wait_until(0.3)  # in the past: a no-op
        assert drv.time == pytest.approx(1.0, abs=case.time_tol)
        k = drv.observation_period
        drv.wait_until(1.0 + 0.5 * k)  # between ticks: lands at or after t
        assert drv.time >= 1.0 + 0.5 * k - case.time_tol


def test_units_straight_and_turn(case: DriverCase) -> None:
    """0.1 m/s on both wheels for 1 s moves ~0.1 m along the heading; opposite speeds turn CCW."""
    with case.make(NAMES) as drv:
        drv.reset(poses=POSES, seed=0)
        drv.command({"r1": WheelSpeeds(0.1, 0.1), "r2": WheelSpeeds(0.1, 0.1)})
        drv.wait_until(case.settle)
        start = drv.observe()
        drv.wait_until(case.settle + 1.0)
        end = drv.observe()
        for n in NAMES:
            d = end.robots[n].pose[:2] - start.robots[n].pose[:2]
            th = POSES[n][2]
            assert np.dot(d, (math.cos(th), math.sin(th))) == pytest.approx(0.1, rel=case.rel_tol)
            assert abs(np.cross((math.cos(th), math.sin(th)), d)) < 0.1 * case.rel_tol + 1e-9
            np.testing.assert_allclose(end.robots[n].wheel_speeds, 0.1, rtol=case.rel_tol)
        # ω = (vr - vl) / L > 0 turns counter-clockwise
        drv.command({"r1": WheelSpeeds(-0.05, 0.05)})
        t0 = drv.time
        drv.wait_until(t0 + case.settle)
        a = drv.observe().robots["r1"].pose[2]
        drv.wait_until(t0 + case.settle + 0.5)
        b = drv.observe().robots["r1"].pose[2]
        assert (b - a) > 0.0
        assert (b - a) / 0.5 == pytest.approx(0.1 / 0.04, rel=max(case.rel_tol, 0.05))


def test_missing_robots_keep_their_command(case: DriverCase) -> None:
    with case.make(NAMES) as drv:
        drv.reset(poses=POSES, seed=0)
        drv.command({"r1": WheelSpeeds(0.1, 0.1)})
        drv.wait_until(0.1)
        drv.command({"r2": WheelSpeeds(0.05, 0.05)})  # r1 keeps 0.1 m/s
        drv.wait_until(0.1 + case.settle + 0.5)
        obs = drv.observe()
        np.testing.assert_allclose(obs.robots["r1"].wheel_speeds, 0.1, rtol=case.rel_tol)
        np.testing.assert_allclose(obs.robots["r2"].wheel_speeds, 0.05, rtol=case.rel_tol)


def test_unknown_robot_is_keyerror(case: DriverCase) -> None:
    with case.make(NAMES) as drv:
        drv.reset(poses=POSES, seed=0)
        with pytest.raises(KeyError, match="nobody"):
            drv.command({"nobody": WheelSpeeds(0.1, 0.1)})
        with pytest.raises(ValueError):
            drv.command({"r1": WheelSpeeds(float("nan"), 0.0)})


def test_stop_zeroes_motion(case: DriverCase) -> None:
    with case.make(NAMES) as drv:
        drv.reset(poses=POSES, seed=0)
        drv.command({n: WheelSpeeds(0.2, 0.15) for n in NAMES})
        drv.wait_until(0.5)
        drv.stop()
        drv.wait_until(0.5 + case.settle)
        a = drv.observe()
        drv.wait_until(1.5 + case.settle)
        b = drv.observe()
        for n in NAMES:
            np.testing.assert_allclose(b.robots[n].pose[:2], a.robots[n].pose[:2], atol=1e-4)
            np.testing.assert_allclose(b.robots[n].wheel_speeds, 0.0, atol=1e-3)


def test_same_seed_same_run(case: DriverCase) -> None:
    def run(seed: int) -> list[np.ndarray]:
        with case.make(NAMES) as drv:
            drv.reset(poses=POSES, seed=seed)
            out = []
            for k in range(1, 31):
                drv.command({"r1": WheelSpeeds(0.1 + 0.003 * k, 0.1), "r2": WheelSpeeds(-0.05, 0.08)})
                drv.wait_until(k * 0.02)
                obs = drv.observe()
                for r in obs.robots.values():
                    out += [r.odometry, r.wheel_speeds] + ([r.pose] if r.pose is not None else [])
            return out

    a, b = run(7), run(7)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_context_manager_closes(case: DriverCase, monkeypatch: pytest.MonkeyPatch) -> None:
    drv = case.make(NAMES)
    calls = []
    original = drv.close
    monkeypatch.setattr(drv, "close", lambda: (calls.append(1), original())[1])
    with drv as entered:
        assert entered is drv
        drv.reset(poses=POSES, seed=0)
    assert calls == [1]
    drv.close()  # idempotent
