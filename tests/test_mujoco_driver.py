"""MujocoDriver against closed forms: straight line, gain/radius-mismatch circles, saturation, the speed
byte, deadband, latency, noise levels, dropouts, firmware odometry, seeds, rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.errors import DriverError, RateError
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sim import RobotKnobs, SimConfig, preset

WS = grid_workspace(4, 6)
START = (0.75, 0.5, 0.0)


def _driver(knobs: RobotKnobs | None = None, *, names: tuple[str, ...] = ("a",), **sim: float) -> MujocoDriver:
    ks = {n: knobs for n in names} if knobs is not None else None
    return MujocoDriver(WS, names, sim=SimConfig(**sim), knobs=ks)


def _trace(drv: MujocoDriver, t_end: float, *, every: float = 0.01, name: str = "a") -> np.ndarray:
    """``(k, 4)`` rows (t, x, y, θ) of the true pose on a grid of ``every`` seconds."""
    rows = []
    t = drv.time
    while t < t_end - 1e-12:
        t = round(t + every, 9)
        drv.wait_until(t)
        rows.append((drv.time, *drv.true_pose(name)))
    return np.array(rows)


def _fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares circle (Kåsa): centre (2,), radius, max |radial residual|."""
    A = np.column_stack([2 * xy[:, 0], 2 * xy[:, 1], np.ones(len(xy))])
    cx, cy, c = np.linalg.lstsq(A, (xy**2).sum(axis=1), rcond=None)[0]
    r = math.sqrt(c + cx**2 + cy**2)
    return np.array([cx, cy]), r, float(np.abs(np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - r).max())


def test_equal_commands_drive_straight() -> None:
    drv = _driver()
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(0.2, 0.2)})
    tr = _trace(drv, 3.0)
    assert np.abs(tr[:, 3]).max() < 1e-6 and np.abs(tr[:, 2] - START[1]).max() < 1e-6
    steady = tr[tr[:, 0] >= 1.0]
    speed = (steady[-1, 1] - steady[0, 1]) / (steady[-1, 0] - steady[0, 0])
    assert speed == pytest.approx(0.2, rel=2e-3)  # P speed loop + stiff contacts: < 0.2 % slower


@pytest.mark.parametrize("eps", [0.02, 0.05])
def test_gain_mismatch_circles_with_closed_form_radius(eps: float) -> None:
    """Right wheel gain 1 + ε: R = (L/2)(2 + ε)/ε, L = the model's wheel distance; within 0.5 %, and a circle.

    (Measured: within 0.08 % for ε in [0.01, 0.1] and v up to 0.4 m/s; the residual is lateral creep.)
    """
    drv = _driver(RobotKnobs(wheel_gain=(1.0, 1.0 + eps)))
    drv.reset(poses={"a": START}, seed=0)
    v = 0.2
    drv.command({"a": WheelSpeeds(v, v)})
    tr = _trace(drv, 8.0)
    steady = tr[tr[:, 0] >= 1.0]
    centre, r, resid = _fit_circle(steady[:, 1:3])
    L = drv.wheel_base
    r_pred = L / 2 * (2 + eps) / eps
    assert pytest.approx(0.040) == L
    assert r == pytest.approx(r_pred, rel=0.005)
    assert resid < 1e-4
    omega = np.diff(np.unwrap(steady[:, 3])) / np.diff(steady[:, 0])
    assert np.median(omega) == pytest.approx(v * eps / L, rel=0.01)  # CCW: the right wheel is faster
    assert centre[1] > START[1]


def test_radius_mismatch_circles() -> None:
    drv = _driver(RobotKnobs(radius_scale=(1.0, 1.05)))
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(0.2, 0.2)})
    tr = _trace(drv, 6.0)
    _, r, resid = _fit_circle(tr[tr[:, 0] >= 1.0][:, 1:3])
    assert r == pytest.approx(0.040 / 2 * 2.05 / 0.05, rel=0.005) and resid < 1e-4


def _steady_wheels(drv: MujocoDriver, left: float, right: float, *, t: float = 0.6) -> np.ndarray:
    drv.command({"a": WheelSpeeds(left, right)})
    drv.wait_until(drv.time + t)
    return drv.true_wheel_speeds("a")


@pytest.mark.slow
def test_saturation_at_the_speed_limit() -> None:
    drv = _driver()
    drv.reset(poses={"a": START}, seed=0)
    top = drv.model.actuator_ctrlrange[0, 1] * drv.wheel_radius
    assert top == pytest.approx(0.6, rel=1e-4)
    np.testing.assert_allclose(_steady_wheels(drv, 1.0, 1.0), top, rtol=3e-3)
    np.testing.assert_allclose(_steady_wheels(drv, -5.0, -5.0), -top, rtol=3e-3)
    # Webots' asymmetric top speeds: 133.33 vs 140 rad/s
    drv = _driver(preset("webots"))
    drv.reset(poses={"a": START}, seed=0)
    ws = _steady_wheels(drv, 1.0, 1.0)
    np.testing.assert_allclose(ws, (133.33 * 0.0045, 140.0 * 0.0045), rtol=3e-3)
    assert drv.wheel_speed_max("a") == pytest.approx((133.33 * 0.0045, 140.0 * 0.0045))


def test_quantization_is_visible() -> None:
    """Set-points between two 5 mm/s steps give the speed of the nearest step, not the request."""
    drv = _driver()
    drv.reset(poses={"a": START}, seed=0)
    seen = []
    for v in (0.1012, 0.1024, 0.1026, 0.1049):
        seen.append(_steady_wheels(drv, v, v, t=0.4)[0])
    np.testing.assert_allclose(seen, [0.100, 0.100, 0.105, 0.105], atol=3e-4)
    assert abs(seen[0] - 0.1012) > 1e-3


def test_deadband() -> None:
    drv = _driver(RobotKnobs(deadband=0.02))
    drv.reset(poses={"a": START}, seed=0)
    np.testing.assert_allclose(_steady_wheels(drv, 0.015, -0.015), 0.0, atol=1e-6)
    assert _steady_wheels(drv, 0.03, 0.03)[0] == pytest.approx(0.03, rel=5e-3)


def test_deadband_per_wheel() -> None:
    """Left 5, right 20 mm/s (issue 27): each wheel's firmware drops |v| < its own deadband (knobs.py chain)."""
    drv = _driver(RobotKnobs(deadband=(0.005, 0.02)))
    drv.reset(poses={"a": START}, seed=0)
    left, right = _steady_wheels(drv, 0.015, 0.015)
    # the right set-point is 0; the stopped wheel is only dragged by the body turning about it (16 µm/s)
    assert left == pytest.approx(0.015, rel=5e-3) and abs(right) < 0.01 * left
    left, right = _steady_wheels(drv, 0.02, 0.02)  # 20 mm/s is not below 20 mm/s
    assert (left, right) == pytest.approx((0.02, 0.02), rel=5e-3)


def _response_onset(latency: float) -> tuple[float, np.ndarray]:
    drv = _driver(RobotKnobs(command_latency=latency))
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(0.2, 0.2)})
    speeds = []
    for k in range(1, 301):
        drv.wait_until(k * 0.001)
        speeds.append(drv.true_wheel_speeds("a")[0])
    s = np.array(speeds)
    return (np.argmax(s > 0.01) + 1) * 0.001, s


@pytest.mark.slow
def test_latency_shifts_the_response_by_the_delay() -> None:
    t0, s0 = _response_onset(0.0)
    t1, s1 = _response_onset(0.05)
    assert t1 - t0 == pytest.approx(0.05, abs=1.5e-3)
    assert np.abs(s1[:49]).max() < 1e-3  # nothing moves before the command arrives
    np.testing.assert_allclose(s1[50:], s0[:-50], atol=2e-3)  # the same response, 50 ms later


def test_latency_must_be_whole_steps() -> None:
    with pytest.raises(RateError, match="command_latency"):
        _driver(RobotKnobs(command_latency=0.0015))
    with pytest.raises(RateError, match="pose_latency"):
        _driver(RobotKnobs(pose_latency=0.015))


def test_rates_checked_at_start_up() -> None:
    with pytest.raises(RateError, match="observation"):
        _driver(observation_period=0.0105)
    with pytest.raises(RateError, match="command"):
        _driver(command_period=0.0025)
    drv = _driver(timestep=0.002, observation_period=0.01, command_period=0.004)
    assert drv.model.opt.timestep == 0.002 and drv.timestep == 0.002


def _run(knobs: RobotKnobs, seed: int, *, names: tuple[str, ...] = ("a", "b", "c")) -> list[np.ndarray]:
    drv = _driver(knobs, names=names)
    drv.reset(poses={n: (0.3 + 0.3 * i, 0.5, 0.0) for i, n in enumerate(names)}, seed=seed)
    out = []
    for k in range(1, 101):
        drv.command({n: WheelSpeeds(0.15, 0.1 + 0.001 * k) for n in names})
        drv.wait_until(k * 0.01)
        obs = drv.observe()
        for r in obs.robots.values():
            out += [r.odometry, r.wheel_speeds, r.pose if r.pose is not None else np.full(3, np.nan)]
        out.append(drv.data.qpos.copy())
    return out


@pytest.mark.slow
def test_same_seed_bit_identical_different_seed_different() -> None:
    worn = preset("worn")
    a, b, c = _run(worn, 11), _run(worn, 11), _run(worn, 12)
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, c, strict=True))
    # motor noise alone changes the physical trajectory (qpos), not only the sensor readings
    mn = RobotKnobs(motor_noise=0.05)
    assert not np.array_equal(_run(mn, 1)[-1], _run(mn, 2)[-1])


def test_pose_noise_and_dropout_statistics() -> None:
    k = RobotKnobs(pose_noise=0.002, pose_heading_noise=0.01, pose_dropout=0.1)
    drv = _driver(k)
    drv.reset(poses={"a": START}, seed=5)
    truth = drv.true_pose("a")
    samples, dropped = [], 0
    n = 2000
    for i in range(1, n + 1):
        drv.wait_until(i * 0.01)
        r = drv.observe().robots["a"]
        if r.pose is None:
            dropped += 1
            assert r.health["pose"] is False
        else:
            assert r.health["pose"] is True
            samples.append(r.pose - truth)
    err = np.array(samples)
    assert abs(dropped / n - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    np.testing.assert_allclose(err.std(axis=0), (0.002, 0.002, 0.01), rtol=0.1)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4 * 0.01 / math.sqrt(len(err)))


@pytest.mark.slow
def test_pose_latency_reports_the_old_pose() -> None:
    """pose_latency = 50 ms: the sample seen at t is the one a latency-free pose source gave at t - 50 ms."""
    lagged, fresh = _driver(RobotKnobs(pose_latency=0.05)), _driver()
    for drv in (lagged, fresh):
        drv.reset(poses={"a": START}, seed=0)
        drv.command({"a": WheelSpeeds(0.2, 0.2)})
    seen = {}
    for k in range(1, 101):
        for drv in (lagged, fresh):
            drv.wait_until(k * 0.01)
        a, b = lagged.observe().robots["a"], fresh.observe().robots["a"]
        seen[k] = b
        # the sensors are evaluated at the start of the last physics step: one step old
        assert b.pose_time == pytest.approx(k * 0.01 - fresh.timestep)
        if k > 5:
            assert a.pose_time == seen[k - 5].pose_time
            np.testing.assert_array_equal(a.pose, seen[k - 5].pose)
    np.testing.assert_allclose(fresh.observe().robots["a"].pose, fresh.true_pose("a"), atol=0.2 * 0.001 + 1e-9)


def _turn_ratio(drv: MujocoDriver, duration: float) -> float:
    """Odometry heading change / true heading change over ``duration`` [s] (both unwrapped)."""
    odo, true = [], []
    t0 = drv.time
    for k in range(round(duration / 0.01) + 1):
        drv.wait_until(t0 + k * 0.01)
        odo.append(drv.observe().robots["a"].odometry[2])
        true.append(drv.true_pose("a")[2])
    do, dt = np.unwrap(odo), np.unwrap(true)
    return float((do[-1] - do[0]) / (dt[-1] - dt[0]))


def test_firmware_odometry() -> None:
    """Straight: odometry agrees with the truth; turning: it over-counts by 40 / 39.5 (its wheel distance)."""
    drv = _driver()
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(0.2, 0.2)})
    drv.wait_until(2.0)
    odo, true = drv.observe().robots["a"].odometry, drv.true_pose("a")
    assert np.abs(odo[:2] - true[:2]).max() < 0.003  # the start transient slips a little
    drv.command({"a": WheelSpeeds(-0.05, 0.05)})
    drv.wait_until(2.5)
    assert _turn_ratio(drv, 1.0) == pytest.approx(0.040 / 0.0395, rel=5e-3)
    # the firmware cannot see a gain mismatch: its odometry goes straight while the robot curves
    drv = _driver(RobotKnobs(wheel_gain=(1.0, 1.05)))
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(0.2, 0.2)})
    drv.wait_until(2.0)
    # (only the start transient, where both motors are torque-limited alike, leaves a small trace)
    assert abs(drv.observe().robots["a"].odometry[2]) < 0.02 and drv.true_pose("a")[2] > 0.3
    np.testing.assert_allclose(drv.observe().robots["a"].wheel_speeds, 0.2, rtol=3e-3)


def test_odometry_noise_and_wheel_base_knobs() -> None:
    drv = _driver(RobotKnobs(odometry_wheel_base=0.041, odometry_noise=0.05))
    drv.reset(poses={"a": START}, seed=0)
    drv.command({"a": WheelSpeeds(-0.05, 0.05)})
    drv.wait_until(0.5)
    # 200 samples of 5 % noise per wheel increment: the ratio is within ~1 % of 40 / 41
    assert _turn_ratio(drv, 2.0) == pytest.approx(0.040 / 0.041, rel=0.015)


def test_set_pose_teleports_and_odometry_does_not_notice() -> None:
    drv = _driver()
    drv.reset(poses={"a": START}, seed=0)
    drv.set_pose("a", (1.2, 0.8, math.pi / 2))
    r = drv.observe().robots["a"]
    np.testing.assert_allclose(r.pose, (1.2, 0.8, math.pi / 2), atol=1e-9)
    np.testing.assert_allclose(r.odometry, START, atol=1e-9)
    drv.command({"a": WheelSpeeds(0.1, 0.1)})
    drv.wait_until(1.0)
    p = drv.true_pose("a")
    assert p[1] > 0.85 and abs(p[0] - 1.2) < 1e-3  # drives along +y from the new pose
    with pytest.raises(KeyError, match="ghost"):
        drv.set_pose("ghost", (0, 0, 0))


def test_knobs_for_unknown_robot_and_presets_by_name() -> None:
    with pytest.raises(KeyError, match="ghost"):
        MujocoDriver(WS, ["a"], knobs={"ghost": RobotKnobs()})
    drv = MujocoDriver(WS, ["a", "b"], sim=SimConfig(preset="worn"), knobs={"b": RobotKnobs()})
    assert drv.knobs["a"] == preset("worn") and drv.knobs["b"] == RobotKnobs()


def test_many_robots_run_and_collide_physically() -> None:
    names = tuple(f"r{i}" for i in range(10))
    drv = _driver(names=names)
    poses = {n: (0.2 + 0.12 * i, 0.3, 0.0) for i, n in enumerate(names)}
    poses["r1"] = (0.32, 0.3, math.pi)  # r0 and r1 face each other, 70 mm apart
    drv.reset(poses=poses, seed=0)
    drv.command({"r0": WheelSpeeds(0.2, 0.2), "r1": WheelSpeeds(0.2, 0.2)})
    drv.wait_until(1.0)
    gap = np.linalg.norm(drv.true_pose("r0")[:2] - drv.true_pose("r1")[:2])
    assert gap > 0.049  # bodies (r = 25 mm) do not pass through each other
    for n in names[2:]:
        np.testing.assert_allclose(drv.true_pose(n)[:2], poses[n][:2], atol=1e-3)


def test_motor_noise_level() -> None:
    """Relative noise σ redrawn each 10 ms command period, through the ~10 ms speed loop.

    A first-order lag τ sampled every T passes std ratio sqrt((1 - a) / (1 + a)), a = exp(-T/τ): 0.68 for
    τ = T; the loop plus the robot's inertia is a little slower, so the ratio must lie in [0.4, 0.8].
    """
    drv = _driver(RobotKnobs(motor_noise=0.05))
    drv.reset(poses={"a": (0.3, 0.5, 0.0)}, seed=3)
    drv.command({"a": WheelSpeeds(0.2, 0.2)})
    drv.wait_until(0.5)
    v = []
    for k in range(1, 401):
        drv.wait_until(0.5 + k * 0.01)
        v.append(drv.true_wheel_speeds("a"))
    v = np.array(v)
    ratio = v.std(axis=0) / (0.05 * 0.2)
    assert np.all((ratio > 0.4) & (ratio < 0.8)), ratio
    np.testing.assert_allclose(v.mean(axis=0), 0.2, rtol=0.01)
    assert abs(np.corrcoef(v[:, 0], v[:, 1])[0, 1]) < 0.35  # independent per wheel (coupled only by the body)


def test_reset_starts_a_new_identical_episode_and_bad_calls() -> None:
    drv = _driver(preset("worn"))

    def episode() -> np.ndarray:
        drv.reset(poses={"a": START}, seed=4)
        drv.command({"a": WheelSpeeds(0.2, 0.1)})
        drv.wait_until(0.7)
        return np.concatenate([drv.data.qpos, drv.observe().robots["a"].odometry])

    assert np.array_equal(episode(), episode())
    assert drv.time == pytest.approx(0.7)
    with pytest.raises(ValueError, match="finite"):
        drv.wait_until(float("inf"))
    with pytest.raises(ValueError, match="pose of robot 'a'"):
        drv.reset(poses={"a": (0.0, 0.0)}, seed=0)
    drv.close()
    with pytest.raises(DriverError, match="closed"):
        drv.command({"a": WheelSpeeds(0.0, 0.0)})
    drv.close()  # idempotent


def test_set_knobs_equals_a_fresh_driver_and_checks_its_arguments() -> None:
    """Swapping knobs on a live driver gives, after reset, the run of a driver built with those knobs."""
    worn = RobotKnobs(wheel_gain=(0.95, 1.0), command_latency=0.02, deadband=0.01)
    fresh = _driver(worn)
    reused = _driver()
    reused.set_knobs("a", worn)
    runs = []
    for drv in (fresh, reused):
        drv.reset(poses={"a": START}, seed=3)
        drv.command({"a": WheelSpeeds(0.2, 0.2)})
        runs.append(_trace(drv, 1.0))
    np.testing.assert_array_equal(runs[0], runs[1])
    with pytest.raises(KeyError, match="'b'"):
        reused.set_knobs("b", worn)
    from hiercon_mj.errors import ConfigError

    with pytest.raises(ConfigError, match="RobotKnobs"):
        reused.set_knobs("a", {"wheel_gain": (1.0, 1.0)})  # type: ignore[arg-type]


def test_observations_are_the_constructors_dataclasses() -> None:
    """observe() builds its RobotObservations with RobotObservation.make: the same frozen dataclass."""
    import dataclasses

    from hiercon_mj.drivers.base import RobotObservation

    drv = _driver(preset("lab"), names=("a", "b"))
    drv.reset(poses={"a": START}, seed=1)
    drv.command({"a": WheelSpeeds(0.05, 0.06)})
    drv.wait_until(0.2)
    for ro in drv.observe().robots.values():
        assert type(ro) is RobotObservation
        again = RobotObservation(*(getattr(ro, f.name) for f in dataclasses.fields(RobotObservation)))
        assert repr(ro) == repr(again) and vars(ro) == vars(again)
        with pytest.raises(dataclasses.FrozenInstanceError):
            ro.pose_time = 0.0  # type: ignore[misc]
    drv.close()
