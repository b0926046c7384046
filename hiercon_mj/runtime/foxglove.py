r"""The run in Foxglove's well-known schemas, beside the project's own topics in the same ``log.mcap``.

Foxglove (what robotics users open an MCAP with) draws messages in its 3-D panel when their schema is
one of its published well-known schemas. :class:`FoxgloveObserver` writes them, JSON-encoded, with the
published JSON schemas (``hiercon_mj/runtime/foxglove_schemas/``, copied unchanged from
github.com/foxglove/foxglove-sdk ``schemas/jsonschema``; MIT licence) as each channel's schema:

Topics (schema; what; when)::

    /foxglove/cells            SceneUpdate      the workspace: each cell a flat cube (axis-aligned rectangle)
                                                or a triangle fan (any convex polygon) in its label's colour
                                                (the MuJoCo floor's: one colour per label), name and label as
                                                text; once at t = 0
    /foxglove/robots           SceneUpdate      each robot's body (cylinder r = 25 mm, h = 30 mm, an arrow
                                                along its heading) in the robot's frame (frame_locked: it
                                                follows the frame); once at t = 0
    /foxglove/plan             SceneUpdate      per robot, the plan's path through its cells' centres (prefix,
                                                suffix, back to the suffix's first cell; LINE_STRIP); at t = 0
                                                and every successful replan
    /foxglove/mpc_horizon      SceneUpdate      per robot, the MPC's predicted positions x_m[0..N]
                                                (LINE_STRIP); every solve, lifetime T
    /foxglove/tf               FrameTransforms  world → each robot's frame: the TRUE pose (driver ground
                                                truth; the estimate where the driver has none, as in the
                                                lab); one message for the team at the pose-log rate
    /foxglove/{robot}/estimate   PoseInFrame    the estimator's output; pose-log rate
    /foxglove/{robot}/mid_state  PoseInFrame    the mid-level state x_m (position; heading = direction of its
                                                velocity, the last one while at rest); every period T
    /foxglove/{robot}/reference  PoseInFrame    the tracker's reference (position; heading = direction of
                                                dp/dt); every tracker period

(schema names with the ``foxglove.`` prefix.)

Frames: ``world`` is the workspace frame (x, y in m, z up; everything lies in z = 0); each robot has a
frame named after it. Timestamps (``timestamp`` fields and the MCAP log time) are the driver time. Units:
m, rad (quaternions about z), s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import cache, lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from hiercon_mj import palette
from hiercon_mj.runtime.observers import RunObserver

SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
#: The published schemas this module writes (schema name → file in :data:`SCHEMA_DIR`).
SCHEMA_FILES: dict[str, str] = {
    "foxglove.SceneUpdate": "SceneUpdate.json",
    "foxglove.FrameTransforms": "FrameTransforms.json",
    "foxglove.PoseInFrame": "PoseInFrame.json",
}
WORLD = "world"
#: Elisa-3 body: cylinder radius and height [m] (hardware facts: r = 25 mm, h = 30 mm).
ROBOT_RADIUS = 0.025
ROBOT_HEIGHT = 0.030
#: Robot colours (RGBA in [0, 1]), cycled in robot order: the project's one palette
#: (:mod:`hiercon_mj.palette`, also the live view's and the video's).
ROBOT_COLOURS: tuple[tuple[float, float, float, float], ...] = tuple(
    palette.rgba(c) for c in palette.ROBOT_COLOURS)
CELL_ALPHA = 0.55
LINE_STRIP = 0  # foxglove.LineType


@cache
def schema_bytes(name: str) -> bytes:
    """The published JSON schema of the well-known type ``name`` (``"foxglove.SceneUpdate"``), as bytes.

    Raises:
        KeyError: a type this module does not write (the message lists those it does).
    """
    if name not in SCHEMA_FILES:
        raise KeyError(f"no Foxglove schema {name!r} here; known: {', '.join(SCHEMA_FILES)}")
    return (SCHEMA_DIR / SCHEMA_FILES[name]).read_bytes()


UNLABELLED_COLOUR = palette.rgba(palette.UNLABELLED_COLOUR)


def label_colour(label: str | None, labels: Sequence[str]) -> tuple[float, float, float, float]:
    """RGBA in [0, 1] of a cell label from the project's one palette (:mod:`hiercon_mj.palette`: the same
    colour in the MuJoCo floor, the figures, the live view and the video; ``None``: unlabelled).

    Raises:
        ValueError: ``label`` is not one of ``labels``.
    """
    if label is None:
        return UNLABELLED_COLOUR
    if label not in set(labels):
        raise ValueError(f"label {label!r} is not one of the workspace's labels {sorted(labels)}")
    return palette.rgba(palette.label_colour(label, labels))


# -- message builders (plain dicts, as the schemas describe them) -------------------------------------


def stamp(t: float) -> dict[str, int]:
    """``{sec, nsec}`` of a driver time ``t`` [s] (t >= 0)."""
    ns = max(0, int(round(float(t) * 1e9)))
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(theta: float) -> dict[str, float]:
    """Quaternion ``{x, y, z, w}`` of a rotation by ``theta`` [rad] about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * theta), "w": math.cos(0.5 * theta)}


def pose(x: float, y: float, theta: float = 0.0, z: float = 0.0) -> dict[str, Any]:
    """``foxglove.Pose`` at (x, y, z) [m], heading ``theta`` [rad]."""
    return {"position": {"x": float(x), "y": float(y), "z": float(z)}, "orientation": yaw_quaternion(theta)}


def colour(rgba: Sequence[float], alpha: float | None = None) -> dict[str, float]:
    """``foxglove.Color`` of an RGBA sequence in [0, 1] (``alpha`` replaces its a)."""
    r, g, b, a = (float(v) for v in rgba)
    return {"r": r, "g": g, "b": b, "a": float(alpha) if alpha is not None else a}


def entity(t: float, eid: str, *, frame_id: str = WORLD, lifetime: float = 0.0, frame_locked: bool = False,
           metadata: Mapping[str, str] | None = None, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """``foxglove.SceneEntity`` (every primitive list present, empty unless given; lifetime 0 = forever)."""
    out: dict[str, Any] = {
        "timestamp": stamp(t), "frame_id": frame_id, "id": eid, "lifetime": stamp(lifetime),
        "frame_locked": frame_locked, "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        out[kind] = primitives.pop(kind, [])
    if primitives:
        raise ValueError(f"unknown SceneEntity primitive list(s): {', '.join(primitives)}")
    return out


def line_strip(points: np.ndarray, rgba: Sequence[float], *, thickness: float, z: float) -> dict[str, Any]:
    """``foxglove.LinePrimitive`` (LINE_STRIP) through ``points`` ``(n, 2)`` [m] at height ``z``."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return {"type": LINE_STRIP, "pose": pose(0.0, 0.0), "thickness": float(thickness), "scale_invariant": False,
            "points": [{"x": float(x), "y": float(y), "z": float(z)} for x, y in pts], "color": colour(rgba),
            "colors": [], "indices": []}


def _is_axis_box(v: np.ndarray) -> bool:
    if len(v) != 4:
        return False
    xs, ys = np.unique(np.round(v[:, 0], 12)), np.unique(np.round(v[:, 1], 12))
    return len(xs) == 2 and len(ys) == 2


def cell_entity(t: float, cell: Any, rgba: Sequence[float], *, thickness: float = 0.001) -> dict[str, Any]:
    """One workspace cell: a flat cube (axis-aligned rectangle) or a triangle fan, name + label as text."""
    v = np.asarray(cell.vertices, dtype=float).reshape(-1, 2)
    c = v.mean(axis=0)
    col = colour(rgba, CELL_ALPHA)
    prims: dict[str, list[dict[str, Any]]] = {}
    if _is_axis_box(v):
        lo, hi = v.min(axis=0), v.max(axis=0)
        prims["cubes"] = [{"pose": pose(*(0.5 * (lo + hi)), z=-0.5 * thickness),
                           "size": {"x": float(hi[0] - lo[0]), "y": float(hi[1] - lo[1]), "z": thickness},
                           "color": col}]
    else:
        pts = []
        for k in range(1, len(v) - 1):  # the vertices are a convex hull in order: a fan from vertex 0
            pts.extend({"x": float(p[0]), "y": float(p[1]), "z": 0.0} for p in (v[0], v[k], v[k + 1]))
        prims["triangles"] = [{"pose": pose(0.0, 0.0), "points": pts, "color": col, "colors": [], "indices": []}]
    text = cell.name if cell.label is None else f"{cell.name} ({cell.label})"
    prims["texts"] = [{"pose": pose(c[0], c[1], z=0.002), "billboard": True, "font_size": 14.0,
                       "scale_invariant": True, "color": colour((0.1, 0.1, 0.1, 1.0)), "text": text}]
    return entity(t, f"cell/{cell.name}", metadata={"cell": cell.name, "label": cell.label or ""}, **prims)


def robot_entity(t: float, robot: str, rgba: Sequence[float]) -> dict[str, Any]:
    """A robot's body in its own frame: a cylinder and an arrow along +x (its heading)."""
    cyl = {"pose": pose(0.0, 0.0, z=0.5 * ROBOT_HEIGHT),
           "size": {"x": 2 * ROBOT_RADIUS, "y": 2 * ROBOT_RADIUS, "z": ROBOT_HEIGHT},
           "bottom_scale": 1.0, "top_scale": 1.0, "color": colour(rgba, 0.9)}
    arrow = {"pose": pose(0.0, 0.0, z=ROBOT_HEIGHT + 0.002), "shaft_length": 0.8 * ROBOT_RADIUS,
             "shaft_diameter": 0.004, "head_length": 0.012, "head_diameter": 0.012, "color": colour((1, 1, 1, 1))}
    return entity(t, f"robot/{robot}", frame_id=robot, frame_locked=True, cylinders=[cyl], arrows=[arrow])


def scene_update(entities: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` adding/replacing ``entities`` (no deletions)."""
    return {"deletions": [], "entities": list(entities)}


# -- the hot paths: the per-tick messages, encoded by orjson from plain dicts -------------------------


@lru_cache(maxsize=64)  # every robot's messages of a tick share t
def _stamp_cached(t: float) -> dict[str, int]:
    return stamp(t)


def pose_in_frame_json(t: float, x: float, y: float, theta: float) -> bytes | None:
    """``foxglove.PoseInFrame`` in ``world`` as JSON bytes (``None`` when a value is not finite)."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
        return None
    return orjson.dumps({"timestamp": _stamp_cached(t), "frame_id": WORLD, "pose": {
        "position": {"x": float(x), "y": float(y), "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * theta), "w": math.cos(0.5 * theta)}}})


def frame_transforms_json(t: float, frames: Sequence[tuple[str, float, float, float]]) -> bytes | None:
    """``foxglove.FrameTransforms``: ``world`` → each ``(child, x, y, theta)`` [m, m, rad], as JSON bytes
    (a frame with a non-finite value is left out; ``None`` when none is left)."""
    ts = _stamp_cached(t)
    transforms = [
        {"timestamp": ts, "parent_frame_id": WORLD, "child_frame_id": child,
         "translation": {"x": float(x), "y": float(y), "z": 0.0},
         "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * theta), "w": math.cos(0.5 * theta)}}
        for child, x, y, theta in frames if math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)]
    return orjson.dumps({"transforms": transforms}) if transforms else None


def _heading(vx: float, vy: float, last: float, *, eps: float = 1e-9) -> float:
    return math.atan2(vy, vx) if vx * vx + vy * vy > eps * eps else last


class FoxgloveObserver(RunObserver):
    """Writes the ``/foxglove/...`` topics (module docstring) into a run log.

    Args:
        log: the :class:`~hiercon_mj.runtime.log.RunLogWriter` (anything with ``write_encoded``).
        pose_every: write the pose/transform topics every this many estimator ticks (``None``: the run
            log's pose rate, ``run.pose_log_period``, default the tracker period).

    The workspace, robots, rates and T come from the run at :meth:`start`.
    """

    timing_stage = "log"

    def __init__(self, log: Any, *, pose_every: int | None = None) -> None:
        self.log = log
        self._pose_every = pose_every
        self.pose_every = 1
        self._schema = {name: schema_bytes(name) for name in SCHEMA_FILES}
        self.names: tuple[str, ...] = ()
        self.mpc_period = 0.0

    def _setup(self, run: Any) -> None:
        exp, rates = run.exp, run.rates
        every = self._pose_every or round((exp.run.pose_log_period or rates.tracker) / rates.estimator)
        self.pose_every = max(1, int(every))
        self.mpc_period = float(exp.mpc.period)
        self.ws = run.ws
        self.names = tuple(run.names)
        labels = sorted(self.ws.labels)
        self._cell_colours = {c.name: label_colour(c.label, labels) for c in self.ws.cells}
        self._robot_colours = {n: ROBOT_COLOURS[i % len(ROBOT_COLOURS)] for i, n in enumerate(self.names)}
        self._centres = {c.name: np.asarray(c.vertices, dtype=float).mean(axis=0) for c in self.ws.cells}
        self._topics = {n: {k: f"/foxglove/{n}/{k}" for k in ("estimate", "mid_state", "reference")}
                        for n in self.names}
        self._mid_heading = dict.fromkeys(self.names, 0.0)
        self._ref_heading = dict.fromkeys(self.names, 0.0)

    def _write(self, topic: str, t: float, schema: str, data: bytes | None) -> None:
        if data is not None:
            self.log.write_encoded(topic, t, data, schema_name=schema, schema=self._schema[schema])

    def _scene(self, topic: str, t: float, entities: Sequence[dict[str, Any]]) -> None:
        data = orjson.dumps(scene_update(entities), option=orjson.OPT_SERIALIZE_NUMPY)
        self._write(topic, t, "foxglove.SceneUpdate", data)

    def start(self, run: Any) -> None:
        self._setup(run)
        self._scene("/foxglove/cells", 0.0, [cell_entity(0.0, c, self._cell_colours[c.name]) for c in self.ws.cells])
        self._scene("/foxglove/robots", 0.0, [robot_entity(0.0, n, self._robot_colours[n]) for n in self.names])

    def sensed(self, t: float, tick: int, samples: Sequence[tuple[str, Any, np.ndarray, np.ndarray]]) -> None:
        if tick % self.pose_every:
            return
        write = self._write
        frames = []
        for name, _ro, e, truth in samples:
            frames.append((name, float(truth[0]), float(truth[1]), float(truth[2])))
            write(self._topics[name]["estimate"], t, "foxglove.PoseInFrame",
                  pose_in_frame_json(t, float(e[0]), float(e[1]), float(e[2])))
        write("/foxglove/tf", t, "foxglove.FrameTransforms", frame_transforms_json(t, frames))

    def plan(self, t: float, entry: dict[str, Any]) -> None:
        robots = entry.get("robots")
        if not entry.get("success") or not robots:
            return
        ents = []
        for name, rp in robots.items():
            cells = [*rp["prefix"], *rp["suffix"], *rp["suffix"][:1]]
            pts = np.array([self._centres[c] for c in cells], dtype=float)
            ents.append(entity(t, f"plan/{name}", metadata={"robot": name},
                               lines=[line_strip(pts, self._robot_colours[name], thickness=0.004, z=0.003)]))
        self._scene("/foxglove/plan", t, ents)

    def solved(self, t: float, solve: Any) -> None:
        res = solve.result
        if not res.success:
            return
        states = np.asarray(res.states, dtype=float).reshape(-1, 4)
        rgba = self._robot_colours[solve.robot]
        self._scene("/foxglove/mpc_horizon", t, [entity(
            t, f"horizon/{solve.robot}", lifetime=self.mpc_period, metadata={"robot": solve.robot},
            lines=[line_strip(states[:, :2], rgba, thickness=0.002, z=0.004)])])

    def period(self, t: float, stacks: Mapping[str, Any]) -> None:
        for s in stacks.values():
            px, py, vx, vy = (float(v) for v in s.mid)
            th = self._mid_heading[s.name] = _heading(vx, vy, self._mid_heading[s.name])
            self._write(self._topics[s.name]["mid_state"], t, "foxglove.PoseInFrame", pose_in_frame_json(t, px, py, th))

    def controlled(self, t: float, robot: str, ref: Any, cmd: Any, wheels: Any) -> None:
        px, py = float(ref.p[0]), float(ref.p[1])
        th = self._ref_heading[robot] = _heading(float(ref.dp[0]), float(ref.dp[1]), self._ref_heading[robot])
        self._write(self._topics[robot]["reference"], t, "foxglove.PoseInFrame", pose_in_frame_json(t, px, py, th))
