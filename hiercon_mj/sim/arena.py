"""Arenas: a workspace's floor with its cells drawn, and N Elisa-3 robots attached (dm_control.mjcf).

Each robot is the MJCF model attached once per name; mjcf namescopes prefix every element, so robot
``"elisa1"`` has the body ``"elisa1/chassis"``, the joint ``"elisa1/wheel_left"``, the actuator
``"elisa1/left_p"``, the sensors ``"elisa1/pose_pos"`` / ``"elisa1/pose_quat"`` (the mocap-like pose
source) and so on. The cells are thin visual prisms (contype 0: they never collide) coloured by label.
Where the workspace's region ends inside the floor (a region that is not convex, or has holes), walls
stand along the boundary, just outside the region: solid boxes that collide with the robots.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from dm_control import mjcf

from hiercon_mj.errors import ConfigError
from hiercon_mj.palette import label_colours as palette_label_colours
from hiercon_mj.palette import rgba, robot_colour
from hiercon_mj.planning.workspace import Workspace
from hiercon_mj.resources import model_path

#: The robot model's visual top plate (models/elisa3.xml): drawn in the robot's palette colour
#: (:func:`hiercon_mj.palette.robot_colour` of its index), not the model's own blue, which is the colour
#: of base cells.
TOP_PLATE_GEOM = "top"
#: The packaged robot model.
#: The shipped robot MJCF (package data: :func:`hiercon_mj.resources.model_path`).
DEFAULT_MODEL_PATH = model_path("elisa3.xml")

#: Gap drawn between neighbouring cells [m] (the floor shows through as a border line).
CELL_BORDER = 0.004
#: Height of the cell prisms [m] (visual only).
CELL_THICKNESS = 0.0005
#: Walls along the region's boundary: thickness and height [m] (an Elisa-3 is about 0.03 m tall).
WALL_THICKNESS = 0.01
WALL_HEIGHT = 0.04
WALL_COLOUR = (0.35, 0.33, 0.30, 1.0)

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


def label_colours(workspace: Workspace) -> dict[str | None, tuple[float, float, float, float]]:
    """RGBA of each label (and ``None``) as drawn on the floor: the one palette of every view
    (:mod:`hiercon_mj.palette`: b blue, g green, d red, others in turn, unlabelled light grey)."""
    return {label: rgba(colour) for label, colour in palette_label_colours(workspace.labels).items()}


def check_robot_names(robot_names: Sequence[str]) -> tuple[str, ...]:
    """Validate robot names (non-empty, unique, usable as MJCF namescopes); returns them as a tuple.

    Raises:
        ConfigError: no names, a duplicate, or a name with characters other than letters, digits, ``_``, ``-``.
    """
    if isinstance(robot_names, str):
        raise ConfigError(f"`robot_names` must be a sequence of names, got the string {robot_names!r}")
    names = tuple(robot_names)
    if not names:
        raise ConfigError("`robot_names` must name at least one robot")
    for n in names:
        if not isinstance(n, str) or not _NAME_RE.match(n):
            raise ConfigError(f"robot name {n!r} must start with a letter or '_' and use only [A-Za-z0-9_-]")
        if names.count(n) > 1:
            raise ConfigError(f"robot name {n!r} is used twice")
    return names


def default_poses(workspace: Workspace, robot_names: Sequence[str]) -> dict[str, tuple[float, float, float]]:
    """Non-overlapping start poses: robot k at the centre of cell k; extra robots in a row beside the region."""
    poses = {}
    xmin, ymin, _, _ = workspace.bounds
    for k, name in enumerate(robot_names):
        if k < len(workspace.cells):
            c = workspace.cells[k].center
            poses[name] = (float(c[0]), float(c[1]), 0.0)
        else:
            j = k - len(workspace.cells)
            poses[name] = (xmin + 0.06 * j, ymin - 0.06, 0.0)
    return poses


def _cell_prism(vertices: np.ndarray) -> np.ndarray:
    """``(2k, 3)`` vertices of a thin prism over the polygon shrunk towards its centroid by ~CELL_BORDER/2."""
    c = vertices.mean(axis=0)
    radius = float(np.max(np.linalg.norm(vertices - c, axis=1)))
    s = max(0.05, 1.0 - CELL_BORDER / max(radius, 1e-9) / 2.0)
    v = c + (vertices - c) * s
    lo = np.column_stack([v, np.full(len(v), 1e-4)])
    hi = np.column_stack([v, np.full(len(v), 1e-4 + CELL_THICKNESS)])
    return np.vstack([lo, hi])


def wall_boxes(workspace: Workspace) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """One box per boundary edge of the region, just outside it: ``(centre (3,), half sizes (3,), yaw)``.

    Units: metres and radians. The region's interior lies left of every ring edge (exterior
    counter-clockwise, holes clockwise), so each wall is offset by half its thickness to the right; each
    box is extended by the thickness at both ends so that corners close.
    """
    out = []
    for ring in workspace.boundary_rings():
        for p, q in zip(ring, np.roll(ring, -1, axis=0), strict=True):
            d = q - p
            length = float(np.linalg.norm(d))
            if length <= 1e-12:
                continue
            right = np.array([d[1], -d[0]]) / length
            mid = (p + q) / 2 + right * WALL_THICKNESS / 2
            half = np.array([length / 2 + WALL_THICKNESS, WALL_THICKNESS / 2, WALL_HEIGHT / 2])
            out.append((np.array([mid[0], mid[1], WALL_HEIGHT / 2]), half, float(math.atan2(d[1], d[0]))))
    return out


def build_arena(
    workspace: Workspace,
    robot_names: Sequence[str],
    *,
    model_path: str | Path | None = None,
    poses: Mapping[str, tuple[float, float, float]] | None = None,
    timestep: float | None = None,
    walls: bool | None = None,
) -> mjcf.RootElement:
    """An MJCF arena: floor, the workspace's cells coloured by label, and one Elisa-3 per robot name (its
    top plate in the robot's palette colour, :data:`TOP_PLATE_GEOM`).

    Args:
        workspace: any planning-layer workspace (convex cells, any shapes).
        robot_names: unique names, used as namescopes (``"<name>/chassis"``...).
        model_path: robot MJCF; default :data:`DEFAULT_MODEL_PATH`.
        poses: start pose (x [m], y [m], θ [rad]) per robot; default :func:`default_poses`.
        timestep: physics timestep [s]; default the robot model's ``option/timestep``.
        walls: draw :func:`wall_boxes` (geoms ``wall_<k>``); default: when the region is not convex or
            has holes (a convex workspace keeps an open floor, as the thesis's lab).

    Returns:
        the root element; compile with ``mjcf.Physics.from_mjcf_model(arena)``.

    Raises:
        ConfigError: bad robot names, a missing model file, or poses for robots not in ``robot_names``.
    """
    names = check_robot_names(robot_names)
    path = Path(model_path) if model_path is not None else DEFAULT_MODEL_PATH
    if not path.is_file():
        raise ConfigError(f"robot model file {str(path)!r} does not exist")
    start = default_poses(workspace, names)
    if poses is not None:
        unknown = sorted(set(poses) - set(names))
        if unknown:
            raise ConfigError(f"pose given for unknown robot {unknown[0]!r}; robots: {', '.join(names)}")
        start.update({k: tuple(map(float, v)) for k, v in poses.items()})

    arena = mjcf.RootElement(model="arena")
    robot_proto = mjcf.from_path(str(path))
    arena.compiler.angle = "radian"
    arena.visual.headlight.ambient = (0.35, 0.35, 0.35)
    arena.visual.headlight.diffuse = (0.25, 0.25, 0.25)
    arena.visual.headlight.specular = (0.0, 0.0, 0.0)
    getattr(arena.visual, "global").offwidth = 1920
    getattr(arena.visual, "global").offheight = 1080

    xmin, ymin, xmax, ymax = workspace.bounds
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    half = max(xmax - xmin, ymax - ymin) / 2 + 0.5
    arena.worldbody.add("geom", name="floor", type="plane", pos=(cx, cy, 0), size=(half, half, 0.05),
                        rgba=(0.55, 0.55, 0.58, 1), friction=(0.8, 0.005, 0.0001))
    arena.worldbody.add("light", name="sun", pos=(cx, cy, 3.0), dir=(0, 0, -1), directional=True,
                        diffuse=(0.4, 0.4, 0.4), specular=(0.05, 0.05, 0.05))
    colours = label_colours(workspace)
    for cell in workspace.cells:
        mesh = arena.asset.add("mesh", name=f"cell_{cell.name}", vertex=_cell_prism(cell.vertices).ravel())
        arena.worldbody.add("geom", name=f"cell_{cell.name}", type="mesh", mesh=mesh, contype=0,
                            conaffinity=0, group=0, rgba=colours[cell.label], mass=0)
    if walls if walls is not None else not workspace.is_convex:
        for k, (centre, half, yaw) in enumerate(wall_boxes(workspace)):
            arena.worldbody.add("geom", name=f"wall_{k}", type="box", pos=centre, size=half,
                                quat=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), rgba=WALL_COLOUR,
                                friction=(0.5, 0.005, 0.0001))
    # Overview camera: straight down, framing the whole workspace (fovy 45°).
    span = max(xmax - xmin, (ymax - ymin) * 16 / 9) * 1.1
    height = max(0.3, span / 2 / math.tan(math.radians(45) / 2) / (16 / 9))
    arena.worldbody.add("camera", name="overview", pos=(cx, cy, height), quat=(1, 0, 0, 0), fovy=45)
    arena.worldbody.add("camera", name="perspective", pos=(cx, ymin - (ymax - ymin) * 0.9, height * 0.8),
                        xyaxes=(1, 0, 0, 0, 0.6, 0.8), fovy=45)

    for k, name in enumerate(names):
        robot = mjcf.from_path(str(path))
        robot.model = name
        top = robot.find("geom", TOP_PLATE_GEOM)
        if top is not None:  # the top plate in the robot's colour (every view, legend swatches included)
            top.rgba = rgba(robot_colour(k))
        x, y, th = start[name]
        frame = arena.worldbody.attach(robot)
        frame.pos = (x, y, 0.0)
        frame.quat = (math.cos(th / 2), 0.0, 0.0, math.sin(th / 2))
        frame.add("freejoint", name="root")
    # After attaching: an attached model's <option> is merged into the arena's, so set ours last.
    arena.option.timestep = float(timestep) if timestep is not None else robot_proto.option.timestep or 0.002
    arena.option.integrator = robot_proto.option.integrator or "implicitfast"
    arena.option.cone = robot_proto.option.cone or "elliptic"
    # Constraint islands as the robot model says (models/elisa3.xml turns them off: measured faster, same
    # results to solver tolerance); MuJoCo's default (on) for a robot model that does not say.
    island = robot_proto.option.flag.island if robot_proto.option.flag is not None else None
    if island is not None:
        arena.option.flag.island = island
    return arena
