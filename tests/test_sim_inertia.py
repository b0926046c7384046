"""The Elisa-3's inertia: recomputed in closed form from the mass-carrying parts, and physically possible.

MuJoCo composes the chassis inertia from the ``mass_*`` geoms of ``models/elisa3.xml``; here the same
parts are read from the XML text and composed by hand (solid cylinder / box formulas, parallel-axis
theorem), and the result is held against bounds any 39 g body inside the robot's radius must satisfy.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from hiercon_mj.sim.arena import DEFAULT_MODEL_PATH

R_BODY = 0.025  # body radius [m] (URDF / Webots)
R_BOUND = 0.027  # bounding radius [m]
MASS = 0.039  # published total [kg]


def _vec(s: str) -> np.ndarray:
    return np.array([float(v) for v in s.split()])


def _parts() -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(mass, position, 3×3 inertia about the part's own centre in the chassis frame) per mass geom."""
    root = ET.parse(DEFAULT_MODEL_PATH).getroot()
    chassis = next(b for b in root.iter("body") if b.get("name") == "chassis")
    out = []
    for g in chassis.findall("geom"):
        if g.get("class") != "mass":
            continue
        m, size, pos = float(g.get("mass")), _vec(g.get("size")), _vec(g.get("pos"))
        if g.get("type") == "cylinder":  # solid cylinder, axis z: Izz = m r²/2, Ixx = Iyy = m (3 r² + L²)/12
            r, h = size
            ax, rad = m * r * r / 2, m * (3 * r * r + (2 * h) ** 2) / 12
            axis = _vec(g.get("zaxis", "0 0 1"))
            axis /= np.linalg.norm(axis)
            inertia = rad * np.eye(3) + (ax - rad) * np.outer(axis, axis)
        elif g.get("type") == "box":  # solid box, half sizes a, b, c
            a, b, c = 2 * size
            inertia = np.diag([m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b)]) / 12
        else:
            raise AssertionError(f"unexpected mass geom type {g.get('type')}")
        out.append((m, pos, inertia))
    return out


def _composite() -> tuple[float, np.ndarray, np.ndarray]:
    parts = _parts()
    mass = sum(m for m, _, _ in parts)
    com = sum(m * p for m, p, _ in parts) / mass
    inertia = np.zeros((3, 3))
    for m, p, i in parts:
        d = p - com
        inertia += i + m * (d @ d * np.eye(3) - np.outer(d, d))  # parallel-axis theorem
    return mass, com, inertia


@pytest.fixture(scope="module")
def model_inertia() -> tuple[float, np.ndarray, np.ndarray]:
    m = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL_PATH))
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.body_iquat[b])
    rot = rot.reshape(3, 3)
    return float(m.body_mass[b]), m.body_ipos[b].copy(), rot @ np.diag(m.body_inertia[b]) @ rot.T


def test_mujoco_composes_what_the_closed_forms_give(model_inertia: tuple[float, np.ndarray, np.ndarray]) -> None:
    mass, com, inertia = _composite()
    m_mj, com_mj, i_mj = model_inertia
    assert m_mj == pytest.approx(mass) and m_mj == pytest.approx(MASS - 0.002)  # 2 × 1 g wheels elsewhere
    np.testing.assert_allclose(com_mj, com, atol=1e-9)
    assert com[2] == pytest.approx(0.015, abs=1e-4)  # the published centre-of-mass height
    np.testing.assert_allclose(i_mj, inertia, rtol=1e-6, atol=1e-12)


def test_inertia_is_physically_possible(model_inertia: tuple[float, np.ndarray, np.ndarray]) -> None:
    m, _, inertia = model_inertia
    ixx, iyy, izz = np.diag(inertia)
    assert np.allclose(inertia, np.diag(np.diag(inertia)), atol=1e-12)  # symmetric robot: principal axes x, y, z
    assert min(ixx, iyy, izz) > 0
    # triangle inequalities of any rigid body's principal moments
    assert ixx + iyy >= izz and iyy + izz >= ixx and izz + ixx >= iyy
    # ring bound: no mass farther than r from the vertical axis → I_zz ≤ m r² (all of it on the rim)
    assert izz <= m * R_BODY**2
    assert izz <= MASS * R_BOUND**2  # the bound the Webots value (4.89e-5) broke: 2.84e-5
    # nor is it a point: the parts spread to the body radius, so more than a disc of half the radius has
    assert izz > 0.5 * m * (R_BODY / 2) ** 2
    # height bound: all mass within 0 ≤ z ≤ 33 mm of a COM at 15 mm → I_xx ≤ m (r² + 18 mm²)
    assert max(ixx, iyy) <= m * (R_BODY**2 + 0.018**2)


def test_spin_up_is_not_slowed_by_an_impossible_inertia() -> None:
    """Yaw inertia about the wheel axis midpoint including the wheels, vs a uniform 39 g cylinder."""
    m = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL_PATH))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    # composite yaw inertia of the whole robot about the vertical axis through the origin
    total = 0.0
    for b in range(1, m.nbody):
        rot = d.ximat[b].reshape(3, 3)
        i_world = rot @ np.diag(m.body_inertia[b]) @ rot.T
        r = d.xipos[b]
        total += i_world[2, 2] + m.body_mass[b] * (r[0] ** 2 + r[1] ** 2)
    uniform = 0.5 * MASS * R_BODY**2
    assert 0.5 * uniform < total < uniform  # mass concentrated towards the axis (battery, motors)
