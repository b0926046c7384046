"""Hardware fallback (thesis ch. 8): go-to-point P-controller, rotate-first rule."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiercon_mj.drivers.ideal import arc_step
from hiercon_mj.tracking import GoToPointController, Reference, TrackingConfig, UnicycleState


def goal(x: float, y: float) -> Reference:
    return Reference(0.0, (x, y))


@settings(max_examples=60, deadline=None)
@given(
    theta=st.floats(-math.pi, math.pi),
    gx=st.floats(-0.5, 0.5),
    gy=st.floats(-0.5, 0.5),
    threshold=st.floats(0.2, math.pi / 2),
)
def test_reaches_the_goal_from_any_heading(theta, gx, gy, threshold):
    cfg = TrackingConfig(mode="hardware", goto_rotate_threshold=threshold)
    ctl = GoToPointController(cfg)
    x, y, th = 0.0, 0.0, theta
    ctl.reset(UnicycleState(x, y, th))
    dt = 0.01
    for k in range(2000):  # 20 s
        cmd = ctl.step(UnicycleState(x, y, th), goal(gx, gy), k * dt)
        heading_error = abs(math.remainder(math.atan2(gy - y, gx - x) - th, 2 * math.pi))
        if math.hypot(gx - x, gy - y) > cfg.goto_tolerance and abs(heading_error - threshold) > 1e-12:
            # the rotate-first rule: never drive while the heading error exceeds the threshold (the
            # oracle's angle wrap may differ from the controller's in the last bit: skip the boundary)
            assert (cmd.v == 0.0) == (heading_error > threshold)
        assert 0.0 <= cmd.v <= cfg.goto_v_max and abs(cmd.omega) <= cfg.goto_omega_max
        if cmd.v == 0.0 and cmd.omega == 0.0:
            break
        x, y, th = arc_step(x, y, th, cmd.v, cmd.omega, dt)
    assert math.hypot(gx - x, gy - y) <= cfg.goto_tolerance


def test_rotate_first_acts_as_configured():
    cfg = TrackingConfig(mode="hardware", goto_rotate_threshold=0.6)
    ctl = GoToPointController(cfg)
    here = UnicycleState(0.0, 0.0, 0.0)
    # goal behind-left: turn in place, counter-clockwise, at the cap
    cmd = ctl.step(here, goal(-0.2, 0.01), 0.0)
    assert cmd.v == 0.0 and cmd.omega == pytest.approx(cfg.goto_omega_max)
    assert ctl.rotate_steps == 1
    # just inside / outside the threshold
    d = 0.2
    inside = ctl.step(here, goal(d * math.cos(0.59), -d * math.sin(0.59)), 0.0)
    outside = ctl.step(here, goal(d * math.cos(0.61), -d * math.sin(0.61)), 0.0)
    assert inside.v > 0 and inside.omega == pytest.approx(-cfg.goto_k_omega * 0.59)
    assert outside.v == 0 and outside.omega == pytest.approx(-cfg.goto_k_omega * 0.61)
    assert ctl.rotate_steps == 2
    # a wider threshold lets the robot drive at 0.61 rad
    wide = GoToPointController(TrackingConfig(mode="hardware", goto_rotate_threshold=0.8))
    assert wide.step(here, goal(d * math.cos(0.61), -d * math.sin(0.61)), 0.0).v > 0


def test_proportional_law_and_stop_at_tolerance():
    cfg = TrackingConfig(mode="hardware")
    ctl = GoToPointController(cfg)
    cmd = ctl.step(UnicycleState(0.0, 0.0, 0.0), goal(0.05, 0.0), 0.0)
    assert cmd.v == pytest.approx(cfg.goto_k_v * 0.05) and cmd.omega == 0.0
    cmd = ctl.step(UnicycleState(0.0, 0.0, 0.0), goal(1.0, 0.0), 0.0)
    assert cmd.v == cfg.goto_v_max
    cmd = ctl.step(UnicycleState(0.0, 0.0, 0.0), goal(0.004, 0.0), 0.0)
    assert (cmd.v, cmd.omega) == (0.0, 0.0) and ctl.reached_steps == 1
