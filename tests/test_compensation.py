"""Driver-layer compensation (hiercon_mj/drivers/compensation.py): the wheel map against a MuJoCo robot with
hidden knobs, the quantizer's error feedback against the 5 mm/s arithmetic, the refusals, the wheel loop's
poles against a time-domain simulation of the same difference equation, and the loop on the motor model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.drivers.compensation import (
    CompensatedDriver,
    LoopGains,
    MapState,
    WheelMap,
    load_wheel_map,
    loop_poles,
    map_wheels,
    save_wheel_map,
    wrap_with_compensation,
)
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.errors import ConfigError
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sim import RobotKnobs
from hiercon_mj.wheels import SPEED_UNIT, WheelSpeeds

WS = grid_workspace(3, 3, cell_size=0.25)
START = (0.2, 0.375, 0.0)
HIDDEN = RobotKnobs(wheel_gain=(0.8, 1.03), radius_scale=(0.99, 1.0), deadband=0.015)


def _drive(driver: object, speeds: WheelSpeeds, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Drive straight at ``speeds`` for ``seconds``; (true start pose, true end pose)."""
    drv = driver
    drv.reset(poses={"r": START}, seed=0)
    p0 = drv.true_pose("r").copy()
    t = 0.0
    while t < seconds - 1e-9:
        drv.observe()
        drv.command({"r": speeds})
        t += 0.05
        drv.wait_until(t)
    return p0, drv.true_pose("r").copy()


def _map(**kw: object) -> WheelMap:
    eff = tuple(g * s for g, s in zip(HIDDEN.wheel_gain, HIDDEN.radius_scale, strict=True))
    return WheelMap(**{"robot": "r", "wheel_gain": eff, "deadband": HIDDEN.deadband, "excitation_s": 20.0, **kw})


@pytest.mark.slow
def test_inverse_gain_drives_a_hidden_asymmetric_robot_straight() -> None:
    raw = MujocoDriver(WS, ["r"], knobs={"r": HIDDEN})
    p0, p1 = _drive(raw, WheelSpeeds(0.08, 0.08), 2.0)
    drift_raw = abs(math.remainder(p1[2] - p0[2], 2 * math.pi))
    comp = CompensatedDriver(MujocoDriver(WS, ["r"], knobs={"r": HIDDEN}), {"r": _map()}, speed_max=0.6,
                             wheel_base=0.041)
    q0, q1 = _drive(comp, WheelSpeeds(0.08, 0.08), 2.0)
    drift = abs(math.remainder(q1[2] - q0[2], 2 * math.pi))
    # closed form of the uncompensated drift: (g_r - g_l) v T / L = 0.238 * 0.08 * 2 / 0.041 ≈ 0.93 rad
    assert drift_raw > 0.5
    assert drift < 0.05 * drift_raw
    dist = math.hypot(*(q1[:2] - q0[:2]))
    assert dist == pytest.approx(0.16, rel=0.05)  # the true speed is the wanted one
    raw.close()
    comp.close()


def test_odometry_is_corrected_by_the_gains() -> None:
    comp = CompensatedDriver(MujocoDriver(WS, ["r"], knobs={"r": HIDDEN}), {"r": _map()}, speed_max=0.6,
                             wheel_base=0.041)
    raw = MujocoDriver(WS, ["r"], knobs={"r": HIDDEN})
    _drive(comp, WheelSpeeds(0.05, 0.08), 1.5)
    _drive(raw, WheelSpeeds(0.05 / _map().wheel_gain[0], 0.08 / _map().wheel_gain[1]), 1.5)
    truth = comp.true_pose("r")
    err_comp = np.linalg.norm(comp.observe().robots["r"].odometry[:2] - truth[:2])
    err_raw = np.linalg.norm(raw.observe().robots["r"].odometry[:2] - raw.true_pose("r")[:2])
    assert err_comp < 0.3 * err_raw
    comp.close()
    raw.close()


def test_sent_speeds_are_radio_levels_and_average_to_the_wanted_speed() -> None:
    m = _map()
    st = MapState()
    want = WheelSpeeds(0.0213, -0.0371)
    sent = np.array([[s.left, s.right] for s in (map_wheels(m, want, st, speed_max=0.6) for _ in range(400))])
    counts = sent / SPEED_UNIT
    assert np.allclose(counts, np.round(counts), atol=1e-9)  # whole radio steps: the driver's quantizer is exact
    assert np.all((np.abs(sent) >= np.asarray(m.deadband) - 1e-12) | (sent == 0))  # never a level the firmware drops
    target = np.array([want.left / m.wheel_gain[0], want.right / m.wheel_gain[1]])
    assert np.allclose(sent.mean(axis=0), target, atol=2 * SPEED_UNIT / 400 + 1e-4)
    plain = map_wheels(m, want, MapState(), speed_max=0.6, dither=False)
    assert abs(plain.left - target[0]) > 1e-3  # rounding alone is off by more than the dithered mean
    # a stop is an exact stop, whatever was carried
    assert map_wheels(m, WheelSpeeds(0.0, 0.0), st, speed_max=0.6) == WheelSpeeds(0.0, 0.0)


def test_saturation_keeps_the_curvature_of_the_true_speeds() -> None:
    m = _map(deadband=0.0)
    s = map_wheels(m, WheelSpeeds(0.3, 0.55), MapState(), speed_max=0.5, dither=False)
    assert max(abs(s.left), abs(s.right)) <= 0.5 + 1e-12
    true_l, true_r = s.left * m.wheel_gain[0], s.right * m.wheel_gain[1]
    assert true_r / true_l == pytest.approx(0.55 / 0.3, rel=0.03)  # within one 5 mm/s step


@pytest.mark.parametrize(("changes", "reason"), [
    ({"wheel_gain": (0.45, 1.0)}, r"implausible fitted left wheel gain 0\.45"),
    ({"wheel_gain": (1.0, 1.6)}, r"implausible fitted right wheel gain 1\.6"),
    ({"excitation_s": 1.5}, "too little excitation"),
    ({"deadband": -0.01}, "`deadband`"),
])
def test_implausible_presets_are_refused(changes: dict, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        _map(**changes)


def test_preset_for_another_robot_or_address_is_refused(tmp_path: Path) -> None:
    path = save_wheel_map(_map(address=3045), tmp_path / "c.toml")
    assert load_wheel_map(path, robot="r", address=3045) == _map(address=3045)
    with pytest.raises(ConfigError, match="for robot 'r', refused for robot 'other'"):
        load_wheel_map(path, robot="other")
    with pytest.raises(ConfigError, match="address 3045, refused for the robot at address 3046"):
        load_wheel_map(path, robot="r", address=3046)
    inner = MujocoDriver(WS, ["r"])
    with pytest.raises(ConfigError, match="address 3045"):
        wrap_with_compensation(inner, [str(path)], wheel_loop="off", speed_max=0.6, wheel_base=0.041,
                               addresses={"r": 1234})
    other = save_wheel_map(_map(robot="ghost"), tmp_path / "g.toml")
    with pytest.raises(ConfigError, match="robot 'ghost', which is not in this experiment"):
        wrap_with_compensation(inner, [str(other)], wheel_loop="off", speed_max=0.6, wheel_base=0.041)
    with pytest.raises(ConfigError, match="needs compensation presets"):
        wrap_with_compensation(inner, [], wheel_loop="pi", speed_max=0.6, wheel_base=0.041)
    (tmp_path / "bad.toml").write_text('robot = "r"\nwheel_gain = [1.0, 1.0]\nexcitation_s = 9.0\ngain = 2\n')
    with pytest.raises(ConfigError, match="unknown key `gain`"):
        load_wheel_map(tmp_path / "bad.toml")
    inner.close()


def _simulate(g: LoopGains, *, dt: float, delay: float, plant_gain: float, steps: int) -> np.ndarray:
    """The loop's difference equation stepped in time (independent of the polynomial): error after a step."""
    d, M = int(round(delay / dt)), int(round(g.window / dt))
    u = np.zeros(steps + d + M)
    integ, err = 0.0, []
    for k in range(steps):
        hist = u[k: k + M]  # u_{k-d-M+1} .. u_{k-d} (zero-padded history)
        y = plant_gain * hist.mean()
        e = 1.0 - y  # unit reference, no feedforward
        out = g.kp * e + integ
        if g.mode == "pi":
            integ += g.ki * dt * e
        u[k + d + M] = out
        err.append(e)
    return np.abs(np.array(err))


@pytest.mark.parametrize("plant_gain", [0.5, 0.75, 1.0, 1.33, 1.5])
def test_default_loop_is_stable_for_every_plausible_gain(plant_gain: float) -> None:
    g = LoopGains()
    poles = loop_poles(g, dt=0.01, delay=0.05, plant_gain=plant_gain)
    assert max(abs(poles)) < 1.0
    e = _simulate(g, dt=0.01, delay=0.05, plant_gain=plant_gain, steps=3000)
    assert e[-200:].max() < 1e-3  # the integrator removes the error: what stable poles promise


def test_poles_agree_with_the_time_domain_on_an_unstable_design() -> None:
    g = LoopGains(kp=0.3, ki=20.0)
    assert max(abs(loop_poles(g, dt=0.01, delay=0.05, plant_gain=1.0))) > 1.0
    e = _simulate(g, dt=0.01, delay=0.05, plant_gain=1.0, steps=3000)
    assert e[-200:].max() > 10.0
    p = LoopGains(mode="p", kp=1.0)
    assert max(abs(loop_poles(p, dt=0.01, delay=0.05, plant_gain=1.0))) < 1.0
    e = _simulate(p, dt=0.01, delay=0.05, plant_gain=1.0, steps=3000)
    assert e[-1] == pytest.approx(1.0 / (1.0 + 1.0), abs=1e-3)  # the P loop's steady error ε/(1 + kp g)


def test_pi_loop_removes_a_gain_error_the_map_missed_on_the_motor_model() -> None:
    wrong = _map(wheel_gain=(1.0, 1.0), deadband=0.015)  # the map misses the 20 % left-wheel loss
    drifts = {}
    for mode in ("off", "p", "pi"):
        inner = MujocoDriver(WS, ["r"], knobs={"r": HIDDEN})
        loop = None if mode == "off" else (LoopGains() if mode == "pi" else LoopGains(mode="p", kp=1.0))
        drv = CompensatedDriver(inner, {"r": wrong}, speed_max=0.6, wheel_base=0.041, loop=loop)
        drv.reset(poses={"r": START}, seed=0)
        t, th = 0.0, []
        while t < 6.0 - 1e-9:
            for _ in range(5):  # the estimator rate: every pose sample
                drv.observe()
                t += 0.01
                drv.wait_until(t)
            drv.command({"r": WheelSpeeds(0.05, 0.05)})
            th.append((t, drv.true_pose("r")[2]))
        arr = np.array(th)
        last = arr[arr[:, 0] > 4.0]  # turn rate over the last 2 s [rad/s]
        drifts[mode] = abs(np.polyfit(last[:, 0], np.unwrap(last[:, 1]), 1)[0])
        drv.close()
    assert drifts["off"] > 0.2  # ≈ 0.24 v / L · ... the uncorrected loss
    assert drifts["p"] < 0.8 * drifts["off"]
    assert drifts["pi"] < 0.25 * drifts["off"]


@pytest.mark.slow
def test_latency_aware_observation_predicts_where_the_next_command_acts() -> None:
    knobs = RobotKnobs(command_latency=0.04, pose_latency=0.02)
    m = WheelMap(robot="r", wheel_gain=(1.0, 1.0), command_latency=0.04, pose_latency=0.02, excitation_s=20.0)
    errs = {}
    for predict in (False, True):
        drv = CompensatedDriver(MujocoDriver(WS, ["r"], knobs={"r": knobs}), {"r": m}, speed_max=0.6,
                                wheel_base=0.041, predict=predict)
        drv.reset(poses={"r": START}, seed=0)
        t, e = 0.0, []
        while t < 2.0 - 1e-9:
            drv.command({"r": WheelSpeeds(0.06, 0.10 + 0.04 * math.sin(3 * t))})  # a varying arc
            t += 0.05
            drv.wait_until(t)
            obs = drv.observe()
            future = None
            if t > 0.5:
                seen = obs.robots["r"].pose.copy()
                # what the command sent now acts on: the truth one command latency later, same commands
                drv.wait_until(t + 0.04)
                future = drv.true_pose("r")
                e.append(np.linalg.norm(seen[:2] - future[:2]))
                t += 0.04
        errs[predict] = float(np.mean(e))
        drv.close()
    assert errs[False] > 0.004  # 60 ms of motion at ~8 cm/s
    assert errs[True] < 0.25 * errs[False]


def test_the_same_compensation_drives_the_lab_driver_over_the_emulated_radio() -> None:
    from hiercon_mj.drivers.emulators import emulated_lab
    from hiercon_mj.drivers.lab import LabConfig

    start = {"r1": (0.15, 0.375, 0.0)}
    drifts = {}
    for compensated in (False, True):
        lab = emulated_lab(MujocoDriver(WS, ["r1"], knobs={"r1": HIDDEN}), workspace=WS, config=LabConfig(),
                           lockstep=True)
        addr = lab.driver.config.robot("r1").address
        d = lab.driver
        if compensated:
            d = CompensatedDriver(d, {"r1": _map(robot="r1", address=addr)}, speed_max=0.6, wheel_base=0.041)
        with d:
            d.reset(poses=start, seed=0)
            th0 = lab.plant.true_pose("r1")[2]
            t = d.time
            while d.time < t + 1.5:
                d.observe()
                d.command({"r1": WheelSpeeds(0.08, 0.08)})
                d.wait_until(d.time + 0.02)
            drifts[compensated] = abs(math.remainder(lab.plant.true_pose("r1")[2] - th0, 2 * math.pi))
    assert drifts[False] > 0.4
    assert drifts[True] < 0.1 * drifts[False]
