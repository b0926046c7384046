"""A move from rest after a hold, in isolation: one :class:`RobotStack` on an exact kinematic unicycle with a
double-integrator "MPC", the case that cost the team scenarios their P1 margin
(docs: findings.md, design.md "Restart after a hold").

x_m arrives creeping (v = 2 mm/s along the heading, below ``REST_SPEED``); the next move is perpendicular,
so the heading gate holds x_m for a period (the held step brakes it, moving it T v = 2 mm) and turns the
robot in place. After the hold x_m is at rest, so the first predicted step is flat (p[1] = p[0] + T v[0])
and the move begins one period later. The plant now stands 2 mm *beside* the path it faces.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hiercon_mj.drivers.ideal import arc_step
from hiercon_mj.runtime.stack import RobotStack
from hiercon_mj.tracking import TrackingConfig, UnicycleState
from hiercon_mj.tracking.base import make_tracker

T = 1.0  # middle-layer period [s]
H = 0.05  # tracker period [s]
N = 15
DV = 0.05  # |u| per step [m/s] (the scenarios' Δv_max)


@dataclasses.dataclass
class _Result:
    states: np.ndarray
    success: bool = True


class _DoubleIntegrator:
    """x[k+1] = (p + T v, v + u) with u steering v towards ``v_goal`` by at most DV per component."""

    def __init__(self, v_goal: tuple[float, float]) -> None:
        self.v_goal = np.asarray(v_goal, dtype=float)

    def step(self, x: np.ndarray, transition: tuple[str, str], n: int) -> _Result:
        states = [np.asarray(x, dtype=float)]
        for _ in range(N):
            p, v = states[-1][:2], states[-1][2:]
            u = np.clip(self.v_goal - v, -DV, DV)
            states.append(np.concatenate([p + T * v, v + u]))
        return _Result(np.array(states))


def _run(**tracking: object) -> dict[str, np.ndarray]:
    """Six periods from x_m = (0, 0, 2 mm/s, 0), robot at the origin facing +x, the move going +y."""
    cfg = TrackingConfig(kd=4.0, **tracking)  # type: ignore[arg-type]
    tracker = make_tracker(cfg)
    tracker.reset(UnicycleState(0.0, 0.0, 0.0, 0.0, 0.0))
    stack = RobotStack("r", 0, mpc=_DoubleIntegrator((0.0, 0.1)), tracker=tracker, tracking=cfg, period=T,
                       horizon=N, lookahead=1, mid=np.array([0.0, 0.0, 0.002, 0.0]), command=("a", "b"))
    pose = [0.0, 0.0, 0.0]
    vw = (0.0, 0.0)
    plant, mids, start_heading = [], [], None
    ticks_per_period = round(T / H)
    for k in range(6 * ticks_per_period + 1):
        t = k * H
        stack.est = np.array(pose)
        stack.vw = vw
        if k % ticks_per_period == 0:
            stack.advance_model(t)
            mids.append((t, *stack.mid))
            if k < 6 * ticks_per_period:
                stack.solve(t)
        plant.append((t, *pose))
        if k == 6 * ticks_per_period:
            break
        _, cmd, _ = stack.control(t)
        if start_heading is None and stack.mid[3] > 0 and t >= 2.0:
            start_heading = pose[2]  # heading when x_m starts to move (t = 2T)
        vw = (cmd.v, cmd.omega)
        for _ in range(5):  # the plant at 10 ms, the command held over the tracker period
            pose = list(arc_step(*pose, cmd.v, cmd.omega, H / 5))
    plant_a = np.array(plant)
    mid_a = np.array(mids)
    lin = np.stack([np.interp(plant_a[:, 0], mid_a[:, 0], mid_a[:, 1 + i]) for i in range(2)], axis=1)
    dev = np.max(np.abs(plant_a[:, 1:3] - lin), axis=1)
    return {"plant": plant_a, "mid": mid_a, "deviation": dev, "start_heading": np.array(start_heading),
            "turn_periods": np.array(stack.turn_periods), "start_periods": np.array(stack.start_periods)}


def test_the_scenario_is_the_teams_weak_spot() -> None:
    r = _run()
    mid = r["mid"]
    assert r["turn_periods"] == 1  # one held period (the perpendicular move turned first) ...
    assert mid[1, 1] == pytest.approx(0.002) and mid[1, 3] == 0.0 and mid[1, 4] == 0.0  # ... braking x_m 2 mm
    assert np.allclose(mid[2, 1:3], mid[1, 1:3])  # the first predicted step after the hold is flat


def test_heading_consistent_restart_keeps_the_heading_and_p1() -> None:
    """The gate keeps turning through the flat period and hands over to the tracker where the reference is
    at rest (t = 2T - u* αT/2 = 1.88 s, first tick 1.9 s): until then the plant stands at the origin, so its
    deviation from the linear interpolation is exactly x̄'s own travel, at most T v = 2 mm (closed form); it
    faces the move when x_m starts, and the whole run stays within 3 mm of x̄ (δ - 2 mm = 8 mm). With the
    thesis's low-speed floor, the law this hand-over was designed against."""
    r = _run(low_speed="floor")
    plant, dev = r["plant"], r["deviation"]
    assert r["start_periods"] == 1
    before = plant[:, 0] < 1.9 - 1e-9
    assert np.max(np.hypot(plant[before, 1], plant[before, 2])) < 1e-12  # turning in place, nothing else
    assert np.max(dev[before]) == pytest.approx(T * 0.002, abs=1e-12)
    assert abs(r["start_heading"] - math.pi / 2) < 0.05
    assert np.max(dev) < 0.003


def test_without_it_the_feedback_law_spins_the_robot_at_its_v_floor() -> None:
    """The old behaviour (tracker restarted at the end of the hold): through the flat period the law sees a
    2 mm error beside the heading at v = v_min, asks ω_d = Kp e / v_min ≈ 3.4 rad/s, and turns the robot
    far off the move before it starts; P1 (δ = 10 mm) keeps less than 2 mm."""
    r = _run(align_start=False, low_speed="floor")
    assert abs(r["start_heading"] - math.pi / 2) > 1.0
    assert np.max(r["deviation"]) > 0.008


@pytest.mark.parametrize("align_start", [True, False])
def test_the_smooth_low_speed_inverse_does_not_spin_at_a_restart_either(align_start: bool) -> None:
    """The default law (``low_speed = "smooth"``: 1/v -> v³/(v⁴ + v_min⁴), zero turn rate at rest) answers
    the same 2 mm error with almost no turn, with or without the hand-over: the robot starts within
    0.15 rad of the move and stays within 3 mm of x̄."""
    r = _run(align_start=align_start)
    assert abs(r["start_heading"] - math.pi / 2) < 0.15
    assert np.max(r["deviation"]) < 0.003
