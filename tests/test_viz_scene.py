"""Scene geometry read from the compiled MuJoCo model, and the helpers the viewers share (no server needed)."""

from __future__ import annotations

import math

import meshcat
import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from hiercon_mj.planning.workspace import grid_workspace, make_cell
from hiercon_mj.sim.arena import build_arena
from hiercon_mj.viz.live import plan_paths
from hiercon_mj.viz.scene import (
    ROOT,
    SceneBuilder,
    cell_colours,
    pose_matrix,
    rgb_hex,
    robot_root_body,
    robot_shapes,
    shape_objects,
    workspace_from_info,
)
from hiercon_mj.viz.synthetic import RecordingWindow

WS = grid_workspace(2, 3, labels={"c11": "a", "c23": "b"})


_MODEL = []


def _compiled():
    """The compiled two-robot arena (compiled once per module)."""
    if not _MODEL:
        physics = mjcf.Physics.from_mjcf_model(build_arena(WS, ["elisa1", "elisa2"]))
        _MODEL.append((physics.model.ptr, physics.data.ptr, physics))
    return _MODEL[0][:2]


def test_robot_shapes_are_the_models_visible_geoms():
    model, _ = _compiled()
    shapes = robot_shapes(model, "elisa1")
    expected = {
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(model.ngeom)
        if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("elisa1/")
        and model.geom_group[g] in (0, 1, 2)
    }
    assert {s.name for s in shapes} == expected
    assert "elisa1/wheel_left_contact" not in expected  # group 3: hidden, as in MuJoCo's viewer
    for s in shapes:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, s.name)
        np.testing.assert_array_equal(s.size, model.geom_size[gid])
        np.testing.assert_array_equal(s.rgba, model.geom_rgba[gid])


def test_robot_shape_poses_reproduce_mujoco_geom_frames_at_another_pose():
    """Pose the robot elsewhere in MuJoCo; T(x, y, θ) · shape.pose must equal MuJoCo's geom frame there."""
    model, _ = _compiled()
    shapes = robot_shapes(model, "elisa2")
    data = mujoco.MjData(model)
    root = robot_root_body(model, "elisa2")
    adr = model.jnt_qposadr[model.body_jntadr[root]]
    x, y, th = 0.61, 0.37, 2.2
    data.qpos[adr:adr + 3] = (x, y, 0.0)
    data.qpos[adr + 3:adr + 7] = (math.cos(th / 2), 0, 0, math.sin(th / 2))
    mujoco.mj_forward(model, data)
    for s in shapes:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, s.name)
        T = pose_matrix(x, y, th) @ s.pose
        np.testing.assert_allclose(T[:3, 3], data.geom_xpos[gid], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], data.geom_xmat[gid].reshape(3, 3), atol=1e-12)


def test_cylinder_axis_maps_meshcat_y_to_mujoco_z():
    model, _ = _compiled()
    body = next(s for s in robot_shapes(model, "elisa1") if s.name == "elisa1/body")
    (_, geom, T), = shape_objects(body)
    assert isinstance(geom, meshcat.geometry.Cylinder)
    assert geom.height == pytest.approx(2 * body.size[1])
    assert geom.radiusTop == pytest.approx(body.size[0])
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], body.pose[:3, :3] @ [0, 0, 1], atol=1e-12)


def test_unknown_robot_names_the_known_ones():
    model, _ = _compiled()
    with pytest.raises(KeyError, match=r"elisa9.*elisa1, elisa2"):
        robot_root_body(model, "elisa9")


def test_cell_colours_come_from_the_arena_geoms():
    model, _ = _compiled()
    colours = cell_colours(model, WS)
    for c in WS.cells:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"cell_{c.name}")
        np.testing.assert_array_equal(colours[c.name], model.geom_rgba[gid])
    assert not np.allclose(colours["c11"], colours["c12"])  # labelled vs unlabelled


def test_workspace_from_info_round_trip_and_error():
    cells = [make_cell("p", [[0, 0], [1, 0], [0, 1]], "a"), make_cell("q", [[1, 0], [1, 1], [0, 1]])]
    info = {"cells": [{"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in cells]}
    ws = workspace_from_info(info)
    assert ws.names == ("p", "q") and ws.label("p") == "a" and ws.label("q") is None
    with pytest.raises(ValueError, match="no `cells`"):
        workspace_from_info({"robots": ["r"]})


def test_pose_matrix_and_colour_helpers():
    T = pose_matrix(1.0, 2.0, math.pi / 2, 0.5)
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [1.0, 3.0, 0.5, 1.0], atol=1e-12)
    assert rgb_hex((1.0, 0.0, 0.5, 1.0)) == 0xFF0080


def test_plan_paths_accepts_plan_message_and_mapping():
    msg = {"robots": {"r1": {"prefix": ["a", "b"], "suffix": ["c", "d"]}}}
    assert plan_paths(msg) == {"r1": ["a", "b", "c", "d", "c"]}
    assert plan_paths({"r1": ["a", "b"]}) == {"r1": ["a", "b"]}

    class RP:
        def __init__(self) -> None:
            self.prefix, self.suffix = ["x"], ["y"]  # the suffix cycle y, y, ...

    class P:
        def __init__(self) -> None:
            self.robots = {"r": RP()}

    assert plan_paths(P()) == {"r": ["x", "y", "y"]}  # the cycle closes on its first cell
    with pytest.raises(TypeError, match="Plan"):
        plan_paths(42)


def test_scene_builder_draws_every_cell_and_robot_geom():
    model, _ = _compiled()
    win = RecordingWindow()
    vis = meshcat.Visualizer(window=win)
    scene = SceneBuilder(vis, WS, ["elisa1", "elisa2"], model=model)
    scene.draw_static()
    objects = {c["path"] for c in win.commands if c["type"] == "set_object"}
    for c in WS.cells:
        assert f"/meshcat/{ROOT}/arena/cells/{c.name}" in objects
    n_geoms = len(robot_shapes(model, "elisa1"))
    robot_objs = [p for p in objects if p.startswith(f"/meshcat/{ROOT}/robots/elisa1/")]
    assert len(robot_objs) == n_geoms + 1  # + the colour tag disc
    assert f"/meshcat/{ROOT}/robots/elisa1/tag" in objects
    # the root transform puts the workspace centre (0.375, 0.25) at the origin
    root_tf = next(c for c in win.commands if c["type"] == "set_transform" and c["path"] == f"/meshcat/{ROOT}")
    M = np.array(root_tf["matrix"], dtype=float).reshape(4, 4).T  # meshcat sends column-major
    np.testing.assert_allclose(M[:2, 3], [-0.375, -0.25], atol=1e-7)
