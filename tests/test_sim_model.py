"""models/elisa3.xml: the constants match the hardware facts, and the robot stays on its wheels."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hiercon_mj.sim.arena import DEFAULT_MODEL_PATH


@pytest.fixture(scope="module")
def robot() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL_PATH))
    return m, mujoco.MjData(m)


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    assert i >= 0, name
    return i


def test_geometry_mass_and_inertia(robot: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    m, _ = robot
    G, B = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY
    body = _id(m, G, "body")
    assert m.geom_size[body, 0] == pytest.approx(0.025)
    assert 2 * m.geom_size[body, 1] == pytest.approx(0.030)
    assert m.body_subtreemass[_id(m, B, "chassis")] == pytest.approx(0.039)
    chassis = _id(m, B, "chassis")
    assert m.body_ipos[chassis, 2] == pytest.approx(0.015, abs=1e-4)  # published centre-of-mass height
    for side, y in (("left", 0.020), ("right", -0.020)):
        assert m.geom_size[_id(m, G, f"wheel_{side}_contact"), 0] == pytest.approx(0.0045)
        np.testing.assert_allclose(m.body_pos[_id(m, B, f"wheel_{side}")], (0.0, y, 0.0045))


def test_speed_limit_is_the_max_speed(robot: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    m, _ = robot
    r = m.geom_size[_id(m, mujoco.mjtObj.mjOBJ_GEOM, "wheel_left_contact"), 0]
    for k in range(m.nu):
        assert m.actuator_ctrlrange[k, 1] * r == pytest.approx(0.6, rel=1e-4)
        assert m.actuator_ctrlrange[k, 0] == -m.actuator_ctrlrange[k, 1]


def test_friction_wheels_high_sliders_low(robot: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    m, _ = robot
    G = mujoco.mjtObj.mjOBJ_GEOM
    wheel = m.geom_friction[_id(m, G, "wheel_left_contact"), 0]
    slider = m.geom_friction[_id(m, G, "slider_front"), 0]
    assert wheel >= 0.8 and slider <= 0.2
    assert m.geom_priority[_id(m, G, "slider_front")] > 0  # wins over the floor's friction


def _floor_model() -> tuple[mujoco.MjModel, mujoco.MjData]:
    spec = mujoco.MjSpec.from_file(str(DEFAULT_MODEL_PATH))
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1], friction=[0.8, 0.005, 0.0001])
    chassis = spec.body("chassis")
    chassis.add_freejoint()
    m = spec.compile()
    return m, mujoco.MjData(m)


def _wheels_touch(m: mujoco.MjModel, d: mujoco.MjData) -> bool:
    wl = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wheel_left_contact")
    wr = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wheel_right_contact")
    geoms = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)}
    return wl in geoms and wr in geoms


def _pitch(d: mujoco.MjData) -> float:
    w, x, y, z = d.qpos[3:7]
    return abs(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))


@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.slow
def test_full_torque_does_not_lift_the_robot(direction: float) -> None:
    """Full-torque starts and hard stops: the robot stays on its wheels and tips < 1° onto a slider.

    Stated bound: on the slider impacts of a hard start or stop the wheels may leave the floor for a few
    milliseconds (soft-contact bounce), at most 10 ms in a row and under 2 % of all steps; while cruising
    they never do.
    """
    m, d = _floor_model()
    mujoco.mj_step(m, d, nstep=300)  # settle
    lost = run = worst = steps = 0
    max_pitch = 0.0
    for speed, n in ((133.0, 1500), (0.0, 500), (-133.0, 1500), (0.0, 500)):
        d.ctrl[:] = direction * speed
        for k in range(n):
            mujoco.mj_step(m, d)
            steps += 1
            touching = _wheels_touch(m, d)
            if speed != 0.0 and k >= 800:
                assert touching, f"a wheel lost contact while cruising at {direction * speed} rad/s"
            run = 0 if touching else run + 1
            lost += not touching
            worst = max(worst, run)
            max_pitch = max(max_pitch, _pitch(d))
    assert max_pitch < math.radians(1.0)
    assert worst <= 10 and lost < 0.02 * steps
    assert d.qpos[2] > -1e-4  # not sunk into the floor


def test_speed_loop_tracks_without_steady_state_error() -> None:
    """The P speed loop (a velocity actuator, see models/elisa3.xml) reaches the set-point within 0.2 %:
    the sliders' drag is the only load, so the P-only steady-state error is that small."""
    m, d = _floor_model()
    mujoco.mj_step(m, d, nstep=300)
    d.ctrl[:] = 50.0
    mujoco.mj_step(m, d, nstep=1000)
    jl = m.jnt_dofadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_left")]
    assert d.qvel[jl] == pytest.approx(50.0, rel=2e-3)
