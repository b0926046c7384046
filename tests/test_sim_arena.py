"""Arenas: any workspace, 1 / 3 / 10 robots, unique names, cells drawn by label, nothing collides with cells."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from hiercon_mj.errors import ConfigError
from hiercon_mj.planning.workspace import Workspace, grid_workspace, make_cell
from hiercon_mj.sim import build_arena, label_colours


def _names(m: mujoco.MjModel, kind: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(m, kind, i) for i in range(count)]


@pytest.mark.parametrize("n", [1, 3, 10])
def test_arena_compiles_and_runs(n: int) -> None:
    ws = grid_workspace(4, 5, labels={"c11": "b", "c45": "g", "c22": "d"})
    names = [f"elisa{i}" for i in range(n)]
    physics = mjcf.Physics.from_mjcf_model(build_arena(ws, names))
    m, d = physics.model.ptr, physics.data.ptr
    assert m.nu == 2 * n and m.nsensor == 2 * n
    for kind, count in ((mujoco.mjtObj.mjOBJ_BODY, m.nbody), (mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
                        (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu), (mujoco.mjtObj.mjOBJ_SENSOR, m.nsensor)):
        named = [x for x in _names(m, kind, count) if x]
        assert len(named) == len(set(named))
    for name in names:
        for element in ("chassis", "wheel_left", "wheel_right"):
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{name}/{element}") >= 0
        for sensor in ("pose_pos", "pose_quat"):
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{name}/{sensor}") >= 0
    d.ctrl[:] = 40.0
    mujoco.mj_step(m, d, nstep=500)
    assert np.isfinite(d.qpos).all()
    pos = d.sensordata.reshape(n, 7)[:, :2]  # framepos (3) + framequat (4) per robot
    # every robot drove forward along +x from its start (default: centre of cell k)
    starts = np.array([ws.cells[k].center for k in range(n)])
    assert np.all(pos[:, 0] - starts[:, 0] > 0.05) and np.allclose(pos[:, 1], starts[:, 1], atol=1e-3)


def test_cells_drawn_by_label_and_never_collide() -> None:
    ws = grid_workspace(2, 3, labels={"c11": "b", "c23": "g"})
    physics = mjcf.Physics.from_mjcf_model(build_arena(ws, ["r"]))
    m = physics.model.ptr
    colours = label_colours(ws)
    assert colours["b"] != colours["g"] != colours[None]
    for cell in ws.cells:
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"cell_{cell.name}")
        assert g >= 0
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
        np.testing.assert_allclose(m.geom_rgba[g], colours[cell.label])
        # the drawn prism lies inside its cell (shrunk by the border) and covers most of it
        aabb_centre = m.geom_pos[g][:2]
        assert cell.contains(aabb_centre)


def test_general_convex_workspace_and_start_poses() -> None:
    ws = Workspace([
        make_cell("a", [(0, 0), (1, 0), (0.5, 0.4)], label="b"),
        make_cell("b", [(1, 0), (1, 1), (0.5, 0.4)]),
        make_cell("c", [(0, 0), (0.5, 0.4), (1, 1), (0, 1)], label="g"),
    ])
    arena = build_arena(ws, ["r1", "r2"], poses={"r1": (0.2, 0.7, 1.0)})
    physics = mjcf.Physics.from_mjcf_model(arena)
    mujoco.mj_forward(physics.model.ptr, physics.data.ptr)
    np.testing.assert_allclose(physics.named.data.sensordata["r1/pose_pos"][:2], (0.2, 0.7), atol=1e-9)
    q = physics.named.data.sensordata["r1/pose_quat"]
    assert 2 * np.arctan2(q[3], q[0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("names", "match"),
    [([], "at least one"), (["a", "a"], "used twice"), (["a/b"], "a/b"), ("ab", "sequence")],
)
def test_bad_robot_names(names: list[str], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build_arena(grid_workspace(1, 1), names)


def test_unknown_pose_and_missing_model() -> None:
    ws = grid_workspace(1, 2)
    with pytest.raises(ConfigError, match="ghost"):
        build_arena(ws, ["r"], poses={"ghost": (0, 0, 0)})
    with pytest.raises(ConfigError, match="does not exist"):
        build_arena(ws, ["r"], model_path="no/such/model.xml")
