"""IdealDriver: exact unicycle behind the Driver interface (rates, timing, saturation, errors, determinism)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiercon_mj.drivers import Driver, WheelSpeeds
from hiercon_mj.drivers.ideal import IdealDriver, arc_step
from hiercon_mj.errors import DriverError, RateError

L = 0.041


def make(**kw) -> IdealDriver:
    return IdealDriver(["a", "b"], **kw)


def test_is_a_driver_with_checked_rates():
    d = make()
    assert isinstance(d, Driver)
    assert d.robot_names == ("a", "b") and d.observation_period == 0.01 and d.command_period == 0.01
    with pytest.raises(RateError, match="observation_period"):
        make(observation_period=0.0105)
    with pytest.raises(RateError, match="command_period"):
        make(command_period=0.0025)
    with pytest.raises(ValueError, match="unique"):
        IdealDriver(["a", "a"])
    with pytest.raises(ValueError, match="`wheel_base`"):
        IdealDriver(["a"], wheel_base=0.0)


def test_constant_wheels_give_the_exact_circle():
    d = make()
    d.reset(poses={"a": (0.1, -0.2, 0.3), "b": (0.0, 0.0, 0.0)})
    vl, vr = 0.10, 0.14
    d.command({"a": WheelSpeeds(vl, vr), "b": WheelSpeeds(0.05, 0.05)})
    d.wait_until(2.5)
    assert d.time == pytest.approx(2.5, abs=1e-12)
    v, w = (vl + vr) / 2, (vr - vl) / L
    R = v / w
    cx, cy = 0.1 - R * math.sin(0.3), -0.2 + R * math.cos(0.3)
    th = 0.3 + w * 2.5
    expect = np.array([cx + R * math.sin(th), cy - R * math.cos(th), math.remainder(th, 2 * math.pi)])
    obs = d.observe()
    np.testing.assert_allclose(obs.robots["a"].pose, expect, atol=1e-12)
    np.testing.assert_allclose(obs.robots["a"].odometry, expect, atol=1e-12)
    np.testing.assert_allclose(obs.robots["b"].pose, [0.125, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(obs.robots["a"].wheel_speeds, [vl, vr])
    assert all(obs.robots["a"].health.values()) and {"link", "pose"} <= set(obs.robots["a"].health)
    assert -math.pi < obs.robots["a"].pose[2] <= math.pi


def test_arc_step_straight_and_small_angle_branches_agree():
    for w in (0.0, 1e-9, 1e-6, 2e-6, 1e-3):
        x, y, th = arc_step(0.0, 0.0, 0.7, 0.2, w, 0.01)
        n = 10000  # many tiny Euler steps as an independent check
        xs, ys, ts = 0.0, 0.0, 0.7
        for _ in range(n):
            xs += 0.2 * math.cos(ts + 0.5 * w * 0.01 / n) * 0.01 / n
            ys += 0.2 * math.sin(ts + 0.5 * w * 0.01 / n) * 0.01 / n
            ts += w * 0.01 / n
        np.testing.assert_allclose([x, y, th], [xs, ys, ts], atol=1e-13)


def test_observations_refresh_at_their_period_and_observe_never_advances_time():
    d = make(observation_period=0.02, command_period=0.01)
    d.reset(poses={"a": (0, 0, 0), "b": (0, 0, 0)})
    d.command({"a": WheelSpeeds(0.1, 0.1)})
    d.wait_until(0.03)
    obs = d.observe()
    assert obs.t == pytest.approx(0.02) and obs.robots["a"].pose_time == pytest.approx(0.02)
    assert obs.robots["a"].pose[0] == pytest.approx(0.002)
    assert d.observe() is obs and d.time == pytest.approx(0.03)
    np.testing.assert_allclose(d.true_pose("a"), [0.003, 0.0, 0.0], atol=1e-15)
    d.wait_until(0.01)  # the past: no-op
    assert d.time == pytest.approx(0.03)


def test_commands_take_effect_at_command_ticks():
    d = IdealDriver(["a"], observation_period=0.001, command_period=0.01, integration_step=0.001)
    d.reset(poses={"a": (0, 0, 0)})
    d.wait_until(0.005)
    d.command({"a": WheelSpeeds(0.1, 0.1)})  # between ticks: applies from t = 0.01
    d.wait_until(0.02)
    assert d.observe().robots["a"].pose[0] == pytest.approx(0.1 * 0.01, abs=1e-15)


def test_per_wheel_saturation_and_errors():
    d = make(wheel_speed_max=0.6)
    with pytest.raises(DriverError, match="before reset"):
        d.observe()
    with pytest.raises(DriverError, match="missing"):
        d.reset(poses={"a": (0, 0, 0)})
    with pytest.raises(DriverError, match="three finite numbers"):
        d.reset(poses={"a": (0, 0, 0), "b": (0, math.nan, 0)})
    d.reset(poses={"a": (0, 0, 0), "b": (0, 0, 0)})
    d.command({"a": WheelSpeeds(2.0, -0.7)})
    d.wait_until(0.01)
    np.testing.assert_allclose(d.observe().robots["a"].wheel_speeds, [0.6, -0.6])
    with pytest.raises(KeyError, match="unknown robot 'zz'"):
        d.command({"zz": WheelSpeeds(0.0, 0.0)})
    with pytest.raises(ValueError, match="finite"):
        d.command({"a": WheelSpeeds(math.inf, 0.0)})


def test_context_manager_stops_and_runs_repeat_bit_for_bit():
    def run(seed):
        with make() as d:
            d.reset(poses={"a": (0, 0, 0), "b": (1, 1, 1)}, seed=seed)
            for k in range(50):
                d.command({"a": WheelSpeeds(0.1 + 0.01 * math.sin(k), 0.12), "b": WheelSpeeds(-0.1, 0.3)})
                d.wait_until((k + 1) * 0.01)
            out = d.observe()
        return d, out

    d1, o1 = run(0)
    _, o2 = run(1)
    for n in ("a", "b"):
        assert np.array_equal(o1.robots[n].pose, o2.robots[n].pose)
    pose = d1.true_pose("a").copy()
    d1.wait_until(1.0)  # closed → stopped
    np.testing.assert_array_equal(d1.true_pose("a"), pose)
