"""The solver settings chosen for speed (models/elisa3.xml: constraint islands off) leave the dynamics as
they were: reference properties recorded with the previous settings (islands on, same model otherwise),
and the previous settings re-enabled in the same process as an independent reference."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sim import RobotKnobs

WS = grid_workspace(4, 6)
START = (0.75, 0.5, 0.0)
_ISLAND = int(mujoco.mjtDisableBit.mjDSBL_ISLAND)

# Recorded with islands on (the settings before the change), 1 ms timestep, nominal robot:
STRAIGHT_SPEED = 0.1997298386  # [m/s] steady speed for 0.2 m/s on both wheels, t in [1, 3] s
CIRCLE_RADIUS = 0.8200707456  # [m] right wheel gain 1.05 at 0.2 m/s (closed form 0.82), t in [1, 8] s
TURN_RATE = 2.4966287528  # [rad/s] wheels (-0.05, 0.05) m/s (closed form 2.5), t in [0.5, 2] s
#: Tolerance on those properties (relative). Measured: islands off reproduces them bit for bit; a 2 ms
#: timestep would move the straight speed by -0.10 % and the turn rate by -0.10 %, and fail.
REL_TOL = 1e-4


def _islands_on(drv: MujocoDriver) -> MujocoDriver:
    drv.model.opt.disableflags &= ~_ISLAND
    return drv


def _trace(drv: MujocoDriver, t_end: float, name: str = "a") -> np.ndarray:
    rows = []
    t = drv.time
    while t < t_end - 1e-12:
        t = round(t + 0.01, 9)
        drv.wait_until(t)
        rows.append((drv.time, *drv.true_pose(name)))
    return np.array(rows)


def _run(knobs: RobotKnobs | None, wheels: tuple[float, float], t_end: float, *, old: bool = False) -> np.ndarray:
    drv = MujocoDriver(WS, ["a"], knobs={"a": knobs} if knobs is not None else None)
    if old:
        _islands_on(drv)
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(*wheels)})
    return _trace(drv, t_end)


def _circle_radius(xy: np.ndarray) -> float:
    A = np.column_stack([2 * xy[:, 0], 2 * xy[:, 1], np.ones(len(xy))])
    cx, cy, c = np.linalg.lstsq(A, (xy**2).sum(axis=1), rcond=None)[0]
    return math.sqrt(c + cx**2 + cy**2)


def test_islands_are_off_in_the_arena() -> None:
    drv = MujocoDriver(WS, ["a", "b"])
    assert drv.model.opt.disableflags & _ISLAND
    assert drv.model.opt.timestep == pytest.approx(0.001)


def test_straight_circle_and_turn_match_the_recorded_reference() -> None:
    tr = _run(None, (0.2, 0.2), 3.0)
    st = tr[tr[:, 0] >= 1.0]
    speed = (st[-1, 1] - st[0, 1]) / (st[-1, 0] - st[0, 0])
    assert speed == pytest.approx(STRAIGHT_SPEED, rel=REL_TOL)

    tr = _run(RobotKnobs(wheel_gain=(1.0, 1.05)), (0.2, 0.2), 8.0)
    assert _circle_radius(tr[tr[:, 0] >= 1.0][:, 1:3]) == pytest.approx(CIRCLE_RADIUS, rel=REL_TOL)

    tr = _run(None, (-0.05, 0.05), 2.0)
    st = tr[tr[:, 0] >= 0.5]
    rate = (np.unwrap(st[:, 3])[-1] - st[0, 3]) / (st[-1, 0] - st[0, 0])
    assert rate == pytest.approx(TURN_RATE, rel=REL_TOL)


def test_one_robot_is_bit_identical_to_islands_on() -> None:
    """Reversals and steps for 3 s: the old settings in the same process give the same poses, bit for bit."""
    traces = []
    for old in (False, True):
        drv = MujocoDriver(WS, ["a"])
        if old:
            _islands_on(drv)
        drv.reset(poses={"a": START}, seed=0)
        rng = np.random.default_rng(1)
        rows = []
        for k in range(6):
            drv.command({"a": WheelSpeeds(*map(float, rng.uniform(-0.3, 0.3, 2)))})
            rows.append(_trace(drv, 0.5 * (k + 1)))
        traces.append(np.vstack(rows))
    np.testing.assert_array_equal(traces[0], traces[1])


@pytest.mark.slow
def test_three_robots_within_the_solver_noise_of_islands_on() -> None:
    """Three separate robots under random steps for 3 s: positions within 1 mm, headings within 10 mrad.

    One global Newton solve and per-island solves agree to the solver's tolerance, and the wheels' and
    sliders' contacts, making and breaking, turn that into ~0.2 mm / 4 mrad here (measured); changing the
    solver tolerance from 1e-8 to 1e-6 with islands on moves a one-robot trace of 6 s of such steps by 0.1 mm.
    """
    names = ("a", "b", "c")
    poses = {"a": (0.3, 0.3, 0.0), "b": (1.0, 0.6, 1.0), "c": (0.5, 1.2, -2.0)}
    out = []
    for old in (False, True):
        drv = MujocoDriver(WS, names)
        if old:
            _islands_on(drv)
        drv.reset(poses=poses, seed=0)
        rng = np.random.default_rng(3)
        rows = []
        for k in range(30):
            drv.command({n: WheelSpeeds(*map(float, rng.uniform(-0.2, 0.2, 2))) for n in names})
            drv.wait_until(round(0.1 * (k + 1), 9))
            rows.append([drv.true_pose(n) for n in names])
        out.append(np.array(rows))
    assert np.abs(out[0][..., :2] - out[1][..., :2]).max() < 1e-3
    assert np.abs(out[0][..., 2] - out[1][..., 2]).max() < 1e-2
