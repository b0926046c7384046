"""Foxglove topics in the run log: every message valid against Foxglove's published JSON schemas
(tests/data/foxglove_schemas, copied from foxglove/foxglove-sdk), and each one equal to what the project's own
topics in the same log say (recomputed here from those topics, not from the observer)."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from hiercon_mj.experiments.config import load_experiment
from hiercon_mj.runtime.log import RunLogWriter, read_run

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = ROOT / "tests" / "data" / "foxglove_schemas"
SCHEMA_FILE = {"foxglove.SceneUpdate": "SceneUpdate.json", "foxglove.FrameTransforms": "FrameTransforms.json",
               "foxglove.PoseInFrame": "PoseInFrame.json"}


def _published(name: str) -> dict[str, Any]:
    return json.loads((PUBLISHED / SCHEMA_FILE[name]).read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal", duration=6.0)
    out = tmp_path_factory.mktemp("fox") / "run"
    run_experiment(exp, out_dir=out, figures=False, status=lambda line: None)
    return out


@pytest.fixture(scope="module")
def messages(run_dir: Path) -> dict[str, list[tuple[int, Any, str, bytes]]]:
    """topic → [(log_time ns, decoded message, schema name, schema data)] for every channel of the log."""
    out: dict[str, list[tuple[int, Any, str, bytes]]] = defaultdict(list)
    with open(run_dir / "log.mcap", "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            out[channel.topic].append((msg.log_time, json.loads(msg.data), schema.name, schema.data))
    return dict(out)


def _fox(messages: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in messages.items() if k.startswith("/foxglove/")}


def _yaw(q: dict[str, float]) -> float:
    return 2.0 * math.atan2(q["z"], q["w"])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.slow
def test_every_foxglove_message_validates_against_the_published_schema(messages: dict[str, Any]) -> None:
    fox = _fox(messages)
    expected = {
        "/foxglove/cells": "foxglove.SceneUpdate", "/foxglove/robots": "foxglove.SceneUpdate",
        "/foxglove/plan": "foxglove.SceneUpdate", "/foxglove/mpc_horizon": "foxglove.SceneUpdate",
        "/foxglove/tf": "foxglove.FrameTransforms", "/foxglove/elisa1/estimate": "foxglove.PoseInFrame",
        "/foxglove/elisa1/mid_state": "foxglove.PoseInFrame",
        "/foxglove/elisa1/reference": "foxglove.PoseInFrame",
    }
    assert {k: v[0][2] for k, v in fox.items()} == expected
    validators = {n: jsonschema.Draft202012Validator(_published(n)) for n in SCHEMA_FILE}
    count = 0
    for topic, msgs in fox.items():
        for log_time, m, name, schema_data in msgs:
            validators[name].validate(m)
            # the schema written into the log is the published one, unchanged
            assert json.loads(schema_data) == _published(name), topic
            for stamped in m.get("transforms", [m]):  # the messages' own stamps are the log time (driver time)
                if "timestamp" in stamped:
                    assert stamped["timestamp"]["sec"] * 10**9 + stamped["timestamp"]["nsec"] == log_time
            count += 1
    assert count > 300


def test_schema_validation_catches_a_malformed_message() -> None:
    """The validator is not vacuous: a PoseInFrame without its quaternion's w, or a SceneEntity missing a
    primitive list, is rejected by the published schemas."""
    from hiercon_mj.runtime.foxglove import entity, pose_in_frame_json, scene_update

    bad = json.loads(pose_in_frame_json(1.5, 0.1, 0.2, 0.3))
    del bad["pose"]["orientation"]["w"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, _published("foxglove.PoseInFrame"))
    ent = entity(0.0, "x")
    del ent["triangles"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(scene_update([ent]), _published("foxglove.SceneUpdate"))


@pytest.mark.slow
def test_cells_drawn_at_their_vertices_with_one_colour_per_label(messages: dict[str, Any]) -> None:
    info = messages["/run/info"][0][1]
    cells = {c["name"]: c for c in info["cells"]}
    (_, update, _, _), = messages["/foxglove/cells"]
    ents = {e["id"]: e for e in update["entities"]}
    assert set(ents) == {f"cell/{n}" for n in cells}
    colour_of: dict[Any, set[tuple[float, ...]]] = defaultdict(set)
    for name, c in cells.items():
        e = ents[f"cell/{name}"]
        v = np.asarray(c["vertices"], dtype=float)
        (cube,) = e["cubes"]  # the ch. 7 grid: axis-aligned rectangles
        centre = (v.min(axis=0) + v.max(axis=0)) / 2
        assert cube["pose"]["position"]["x"] == pytest.approx(centre[0])
        assert cube["pose"]["position"]["y"] == pytest.approx(centre[1])
        assert (cube["size"]["x"], cube["size"]["y"]) == pytest.approx(tuple(v.max(axis=0) - v.min(axis=0)))
        col = cube["color"]
        colour_of[c["label"]].add((col["r"], col["g"], col["b"]))
        assert e["texts"][0]["text"].startswith(name)
    assert all(len(s) == 1 for s in colour_of.values())  # one colour per label ...
    assert len({next(iter(s)) for s in colour_of.values()}) == len(colour_of)  # ... and different labels differ


@pytest.mark.slow
def test_poses_transforms_mid_state_and_reference_equal_the_projects_own_topics(
        run_dir: Path, messages: dict[str, Any]) -> None:
    log = read_run(run_dir)
    assert not any(k.startswith("/foxglove/") for k in log.topics)  # the project's reader skips them

    def series(topic: str) -> tuple[np.ndarray, np.ndarray]:
        rows = []
        for lt, m, _, _ in messages[topic]:
            if "transforms" in m:
                (tf,) = m["transforms"]  # one robot
                assert tf["child_frame_id"] == "elisa1" and tf["parent_frame_id"] == "world"
                p, q = tf["translation"], tf["rotation"]
            else:
                p, q = m["pose"]["position"], m["pose"]["orientation"]
            rows.append((lt * 1e-9, p["x"], p["y"], _yaw(q)))
        a = np.asarray(rows)
        return a[:, 0], a[:, 1:]

    # the robot frame is the true pose; the estimate is a PoseInFrame
    for topic, own in (("/foxglove/tf", "pose_true"), ("/foxglove/elisa1/estimate", "estimate")):
        t, xyz = series(topic)
        ref = log.robot("elisa1", own)
        np.testing.assert_allclose(t, ref.t, atol=1e-9)
        np.testing.assert_allclose(xyz[:, :2], ref.stack("x", "y"), atol=1e-12)
        np.testing.assert_allclose(_wrap(xyz[:, 2] - ref["theta"]), 0.0, atol=1e-9)
    # reference: position and heading = direction of dp/dt (the last one while at rest)
    t, xyz = series("/foxglove/elisa1/reference")
    ref = log.robot("elisa1", "reference")
    np.testing.assert_allclose(xyz[:, :2], ref.stack("px", "py"), atol=1e-12)
    moving = np.hypot(ref["vx"], ref["vy"]) > 1e-6
    assert moving.sum() > 50
    np.testing.assert_allclose(_wrap(xyz[moving, 2] - np.arctan2(ref["vy"], ref["vx"])[moving]), 0.0, atol=1e-9)
    # x_m: the state each MPC solve started from, at the period boundaries
    t, xyz = series("/foxglove/elisa1/mid_state")
    mpc = log.robot("elisa1", "mpc")
    state = np.asarray(mpc["state"], dtype=float)
    np.testing.assert_allclose(t, mpc.t, atol=1e-9)
    np.testing.assert_allclose(xyz[:, :2], state[:, :2], atol=1e-12)


@pytest.mark.slow
def test_plan_path_and_mpc_horizon(messages: dict[str, Any], run_dir: Path) -> None:
    log = read_run(run_dir)
    info = log.info
    centre = {c["name"]: np.asarray(c["vertices"], dtype=float).mean(axis=0) for c in info["cells"]}
    plan = log.topic("/plan").messages[0]["robots"]["elisa1"]
    cells = [*plan["prefix"], *plan["suffix"], plan["suffix"][0]]
    (_, update, _, _), = messages["/foxglove/plan"]
    (ent,) = update["entities"]
    (line,) = ent["lines"]
    assert line["type"] == 0  # LINE_STRIP
    pts = np.array([[p["x"], p["y"]] for p in line["points"]])
    np.testing.assert_allclose(pts, np.array([centre[c] for c in cells]), atol=1e-12)
    mpc = log.robot("elisa1", "mpc")
    horizons = messages["/foxglove/mpc_horizon"]
    ok = [m for m in mpc.messages if m["success"]]
    assert len(horizons) == len(ok) > 3
    for (lt, upd, _, _), m in zip(horizons, ok, strict=True):
        (e,) = upd["entities"]
        assert lt * 1e-9 == pytest.approx(m["t"]) and e["lifetime"] == {"sec": 1, "nsec": 0}  # T = 1 s
        pts = np.array([[p["x"], p["y"]] for p in e["lines"][0]["points"]])
        np.testing.assert_allclose(pts, np.asarray(m["states"])[:, :2], atol=1e-12)


def test_a_polygon_cell_is_a_triangle_fan_of_its_area() -> None:
    from hiercon_mj.planning.workspace import make_cell
    from hiercon_mj.runtime.foxglove import cell_entity, scene_update

    verts = [(0.0, 0.0), (0.3, 0.0), (0.4, 0.2), (0.1, 0.35), (-0.05, 0.15)]
    cell = make_cell("p1", verts, "a")
    ent = cell_entity(2.0, cell, (0.2, 0.4, 0.6, 1.0))
    jsonschema.validate(scene_update([ent]), _published("foxglove.SceneUpdate"))
    assert ent["cubes"] == []
    pts = np.array([[p["x"], p["y"]] for p in ent["triangles"][0]["points"]]).reshape(-1, 3, 2)
    area = sum(0.5 * abs(np.cross(b - a, c - a)) for a, b, c in pts)
    x, y = np.array(verts).T
    shoelace = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert area == pytest.approx(shoelace, rel=1e-12)


@pytest.mark.slow
def test_switch_off_and_topic_guard(tmp_path: Path) -> None:
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal", duration=2.0)
    exp = exp.replace(run=dataclasses.replace(exp.run, foxglove=False, tables="none"))
    run_experiment(exp, out_dir=tmp_path / "run", figures=False, status=lambda line: None)
    with open(tmp_path / "run" / "log.mcap", "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
    assert "/robot/elisa1/pose_true" in topics and not any(t.startswith("/foxglove/") for t in topics)
    assert not (tmp_path / "run" / "samples.parquet").exists()
    with RunLogWriter(tmp_path / "x.mcap") as log, pytest.raises(ValueError, match="/robot/a/pose_true"):
        log.write_encoded("/robot/a/pose_true", 0.0, b"{}", schema_name="foxglove.PoseInFrame", schema=b"{}")


def test_colours_match_the_mujoco_floor_and_the_live_view() -> None:
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.runtime import foxglove
    from hiercon_mj.sim import arena
    from hiercon_mj.viz import scene

    ws = grid_workspace(2, 2, labels={"c11": "b", "c22": "g", "c12": "d"})
    floor = arena.label_colours(ws)
    for label in ("b", "g", "d"):
        assert np.allclose(foxglove.label_colour(label, ["b", "g", "d"])[:3], floor[label][:3], atol=1e-9), label
    assert [round(c * 255) for rgba in foxglove.ROBOT_COLOURS for c in rgba[:3]] == [
        (h >> s) & 255 for h in scene.ROBOT_COLOURS for s in (16, 8, 0)]
    with pytest.raises(ValueError, match="'z'"):
        foxglove.label_colour("z", ["a", "b"])


@pytest.mark.slow
def test_team_transforms_in_one_message_and_a_colour_per_robot(tmp_path: Path) -> None:
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    exp = with_run_options(load_experiment(ROOT / "experiments" / "team3.toml"), driver="ideal", duration=3.0)
    run_experiment(exp, out_dir=tmp_path / "run", figures=False, status=lambda line: None)
    msgs: dict[str, list[Any]] = defaultdict(list)
    with open(tmp_path / "run" / "log.mcap", "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages():
            if channel.topic.startswith("/foxglove/"):
                jsonschema.validate(json.loads(m.data), _published(schema.name))
            msgs[channel.topic].append(json.loads(m.data))
    names = [r.name for r in exp.robots]
    assert len(names) == 3
    for name in names:
        truth = msgs[f"/robot/{name}/pose_true"]
        tfs = [next(tf for tf in m["transforms"] if tf["child_frame_id"] == name) for m in msgs["/foxglove/tf"]]
        assert len(tfs) == len(truth)
        np.testing.assert_allclose([[tf["translation"]["x"], tf["translation"]["y"]] for tf in tfs],
                                   [[p["x"], p["y"]] for p in truth], atol=1e-12)
    assert all(len(m["transforms"]) == 3 for m in msgs["/foxglove/tf"])
    (plan,) = msgs["/foxglove/plan"]
    colours = {e["id"]: tuple(e["lines"][0]["color"].values()) for e in plan["entities"]}
    assert set(colours) == {f"plan/{n}" for n in names} and len(set(colours.values())) == 3
    (robots,) = msgs["/foxglove/robots"]
    assert {e["frame_id"] for e in robots["entities"]} == set(names)
