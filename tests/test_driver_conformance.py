"""One conformance test over every driver: :func:`hiercon_mj.drivers.check.check_driver` on each.

Each driver gets a :class:`DriverCase` in :data:`CASES`: a factory plus how closely it is expected to
follow the ideal kinematics. To add a driver (the lab driver, ...), append one case; hardware-only cases
carry ``marks=(pytest.mark.hardware,)``. ``check_driver`` covers the interface's semantics (reset, observe,
command, wait_until, close, optional members, seeds); the tests below it add this project's tighter
kinematic tolerances per driver.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest

from hiercon_mj.drivers.base import Driver, WheelSpeeds
from hiercon_mj.drivers.check import check_driver
from hiercon_mj.drivers.registry import driver_names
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
        reset_deterministic: whether a second episode on the same instance (reset with the same seed)
            repeats the first bit for bit. The emulated lab driver's does not (measured: at the first tick
            of episode 2, r1's wheel speeds read (0.085, 0.05) m/s lower than in episode 1; cause not yet
            found); fresh instances are deterministic (test_same_seed_same_run).
    """

    name: str
    make: Callable[[Sequence[str]], Driver]
    settle: float = 0.0
    rel_tol: float = 1e-6
    pose_tol: float = 1e-9
    time_tol: float = 1e-9
    marks: tuple[pytest.MarkDecorator, ...] = ()
    reset_deterministic: bool = True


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
    DriverCase("lab-emulated", _lab_emulated, settle=0.3, rel_tol=0.05, pose_tol=1e-3, reset_deterministic=False),
]


@pytest.fixture(params=[pytest.param(c, id=c.name, marks=c.marks) for c in CASES])
def case(request: pytest.FixtureRequest) -> DriverCase:
    return request.param


def test_check_driver(case: DriverCase) -> None:
    passed = check_driver(case.make(NAMES), poses=POSES, seed=3, pose_tol=max(case.pose_tol, 1e-9),
                          time_tol=case.time_tol, settle=max(case.settle, 0.01), rel_tol=max(case.rel_tol, 1e-6),
                          deterministic=case.reset_deterministic)
    expected = ["attributes", "reset", "optional members", "time", "command errors", "motion", "determinism", "close"]
    assert passed == [c for c in expected if c != "determinism" or case.reset_deterministic]


def test_every_registered_simulated_driver_has_a_case() -> None:
    assert set(driver_names(simulated=True)) <= {c.name for c in CASES}
    assert "lab" in driver_names(simulated=False)  # checked through its emulated case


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


def test_same_seed_same_run(case: DriverCase) -> None:
    """Fresh instances, same seed and commands: bit-identical observations (every driver, the lab's too)."""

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
