"""The meshcat scene of a run: arena cells, robots as their MJCF geometry, plan, MPC horizon, reference.

Everything physical is read from the compiled MuJoCo model (the arena of :func:`hiercon_mj.sim.build_arena`):
each robot's visible geoms (type, size, colour, pose relative to the robot's free body at ``qpos0``) and
the cells' colours (geoms ``cell_<name>``). Nothing here duplicates the model's constants.

Scene tree (meshcat paths)::

    /hiercon                        root; translated so that the workspace's centre is at the origin
      arena/floor, arena/cells/<c>  the floor slab and one flat polygon per cell, coloured by label
      robots/<robot>/g<k>           the robot's geoms; /hiercon/robots/<robot> carries the pose (x, y, θ)
      robots/<robot>/tag            a flat disc in the robot's overlay colour under it (tells robots apart)
      plan/<robot>/s<k>             the planned cell path (flat segments between cell centres)
      mpc/<robot>                   the current MPC prediction (points p_0..p_N, joined by a line)
      mpc/<robot>/p<k>              (replay only) the N + 1 predicted points as beads
      reference/<robot>             the tracking reference point
      trail/<robot>                 (replay only) the whole realised path

Coordinates: world frame of the run (x, y on the floor [m], z up).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import meshcat
import meshcat.geometry as mg
import mujoco
import numpy as np

from hiercon_mj import palette
from hiercon_mj.palette import hex_int
from hiercon_mj.planning.workspace import Workspace, make_cell

ROOT = "hiercon"
#: Height [m] at which paths and horizons are drawn (above the cells, below the robots' tops).
OVERLAY_Z = 0.002
#: Colours (0xRRGGBB) of per-robot overlays, cycled in robot order (:data:`hiercon_mj.palette.ROBOT_COLOURS`).
ROBOT_COLOURS: tuple[int, ...] = tuple(hex_int(c) for c in palette.ROBOT_COLOURS)
#: MuJoCo's default visible geom groups (``mjvOption.geomgroup``: 0, 1, 2 on).
VISIBLE_GROUPS: tuple[int, ...] = (0, 1, 2)


@dataclasses.dataclass(frozen=True)
class GeomShape:
    """One robot geom as drawn: MuJoCo type, size, colour and pose in the robot's root frame.

    Attributes:
        name: the geom's name in the compiled model (``"elisa1/body"``), or ``"geom<id>"``.
        kind: ``"sphere"``, ``"capsule"``, ``"ellipsoid"``, ``"cylinder"``, ``"box"`` or ``"mesh"``.
        size: ``(3,)`` MuJoCo ``geom_size`` [m] (half-sizes / radius, half-length).
        rgba: ``(4,)`` colour in [0, 1].
        pose: ``(4, 4)`` homogeneous transform from the geom frame to the robot's root (free) body frame.
        vertices: ``(n, 3)`` mesh vertices in the geom frame [m] (``kind == "mesh"`` only).
        faces: ``(m, 3)`` vertex indices (``kind == "mesh"`` only).
    """

    name: str
    kind: str
    size: np.ndarray
    rgba: np.ndarray
    pose: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


_KINDS = {
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_MESH: "mesh",
}


def robot_root_body(model: mujoco.MjModel, robot: str) -> int:
    """Id of robot ``robot``'s root body (dm_control's attachment frame ``"<robot>/"``, holding the free joint).

    Raises:
        KeyError: the model has no such body (the message lists the robots it has).
    """
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{robot}/")
    if bid < 0:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or "" for i in range(model.nbody)]
        robots = sorted({n[:-1] for n in names if n.endswith("/")})
        raise KeyError(f"the model has no robot {robot!r} (no body {robot + '/'!r}); robots: {', '.join(robots)}")
    return int(bid)


def _frame(pos: np.ndarray, mat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(mat, dtype=float).reshape(3, 3)
    T[:3, 3] = pos
    return T


def robot_shapes(model: mujoco.MjModel, robot: str, *, groups: Sequence[int] = VISIBLE_GROUPS) -> list[GeomShape]:
    """The visible geoms of ``robot`` in ``model``, posed in the robot's root frame (at ``qpos0``).

    Args:
        model: a compiled arena (``mjcf.Physics.from_mjcf_model(build_arena(...)).model.ptr``).
        robot: a robot name of the arena.
        groups: geom groups to include (default MuJoCo's visible ones; the Elisa-3's wheel contact
            spheres are group 3 and its sites group 4, hidden like in MuJoCo's own viewer).

    Raises:
        KeyError: unknown robot.
    """
    root = robot_root_body(model, robot)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    T_root_inv = np.linalg.inv(_frame(data.xpos[root], data.xmat[root]))
    shapes = []
    wanted = set(int(g) for g in groups)
    for gid in range(model.ngeom):
        if int(model.body_rootid[model.geom_bodyid[gid]]) != root or int(model.geom_group[gid]) not in wanted:
            continue
        kind = _KINDS.get(int(model.geom_type[gid]))
        if kind is None:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid) or f"geom{gid}"
        pose = T_root_inv @ _frame(data.geom_xpos[gid], data.geom_xmat[gid])
        verts = faces = None
        if kind == "mesh":
            mid = int(model.geom_dataid[gid])
            va, vn = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
            fa, fn = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
            verts = np.array(model.mesh_vert[va : va + vn], dtype=float)
            faces = np.array(model.mesh_face[fa : fa + fn], dtype=np.int64)
        shapes.append(GeomShape(name, kind, np.array(model.geom_size[gid], dtype=float),
                                np.array(model.geom_rgba[gid], dtype=float), pose, verts, faces))
    return shapes


def cell_colours(model: mujoco.MjModel | None, workspace: Workspace) -> dict[str, np.ndarray]:
    """RGBA per cell: the arena geom ``cell_<name>``'s ``geom_rgba`` (what MuJoCo draws), else the label palette."""
    from hiercon_mj.sim.arena import label_colours

    palette = label_colours(workspace)
    out = {}
    for c in workspace.cells:
        gid = -1 if model is None else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"cell_{c.name}")
        out[c.name] = np.array(model.geom_rgba[gid] if gid >= 0 else palette[c.label], dtype=float)
    return out


def compile_arena(workspace: Workspace, robot_names: Sequence[str], *, model_path: Any = None) -> mujoco.MjModel:
    """Compile :func:`hiercon_mj.sim.build_arena` for ``workspace`` and ``robot_names`` (an ``MjModel``)."""
    from dm_control import mjcf

    from hiercon_mj.sim.arena import build_arena

    arena = build_arena(workspace, list(robot_names), model_path=model_path)
    return mjcf.Physics.from_mjcf_model(arena).model.ptr


def workspace_from_info(info: Mapping[str, Any]) -> Workspace:
    """The workspace recorded in a run's ``/run/info`` message (``cells``: name, vertices, label).

    Raises:
        ValueError: the message has no ``cells`` (not a hiercon run log, or one without its header).
    """
    cells = info.get("cells")
    if not cells:
        raise ValueError("the run log's /run/info has no `cells`; cannot rebuild the workspace")
    return Workspace([make_cell(c["name"], c["vertices"], c.get("label")) for c in cells])


# -- meshcat helpers ---------------------------------------------------------------------------------


def rgb_hex(rgba: Sequence[float]) -> int:
    """``0xRRGGBB`` of an RGBA colour in [0, 1]."""
    r, g, b = (int(round(255 * min(max(float(v), 0.0), 1.0))) for v in rgba[:3])
    return (r << 16) | (g << 8) | b


def pose_matrix(x: float, y: float, theta: float, z: float = 0.0) -> np.ndarray:
    """``(4, 4)`` transform of a planar pose: translation (x, y, z) [m], rotation θ [rad] about z."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


_CYL_Y_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])  # Rx(+90°): y → z


def _material(rgba: Sequence[float]) -> mg.MeshLambertMaterial:
    return mg.MeshLambertMaterial(color=rgb_hex(rgba), opacity=float(rgba[3]))


def shape_objects(shape: GeomShape) -> list[tuple[str, Any, np.ndarray]]:
    """meshcat ``(suffix, geometry, transform)`` parts of one geom (a capsule is a cylinder and two spheres).

    meshcat's cylinder axis is y, MuJoCo's is z; the transform includes the fix.
    """
    s = shape.size
    if shape.kind == "sphere":
        return [("", mg.Sphere(float(s[0])), shape.pose)]
    if shape.kind == "ellipsoid":
        return [("", mg.Ellipsoid([float(v) for v in s]), shape.pose)]
    if shape.kind == "box":
        return [("", mg.Box([2 * float(v) for v in s]), shape.pose)]
    if shape.kind == "cylinder":
        return [("", mg.Cylinder(2 * float(s[1]), float(s[0])), shape.pose @ _CYL_Y_TO_Z)]
    if shape.kind == "capsule":
        up = np.eye(4)
        up[2, 3] = float(s[1])
        down = np.eye(4)
        down[2, 3] = -float(s[1])
        return [
            ("", mg.Cylinder(2 * float(s[1]), float(s[0])), shape.pose @ _CYL_Y_TO_Z),
            ("_a", mg.Sphere(float(s[0])), shape.pose @ up),
            ("_b", mg.Sphere(float(s[0])), shape.pose @ down),
        ]
    if shape.kind == "mesh" and shape.vertices is not None and shape.faces is not None:
        return [("", mg.TriangularMeshGeometry(shape.vertices, shape.faces), shape.pose)]
    return []


def polygon_mesh(vertices: np.ndarray, z: float) -> mg.TriangularMeshGeometry:
    """A flat convex polygon (``(k, 2)`` CCW vertices [m]) at height ``z`` as a triangle fan."""
    v = np.column_stack([np.asarray(vertices, dtype=float), np.full(len(vertices), z)])
    faces = np.array([[0, i, i + 1] for i in range(1, len(v) - 1)])
    return mg.TriangularMeshGeometry(v, faces)


def text_mesh(text: str, *, x: float, y: float, height: float, z: float = 0.0005) -> tuple[np.ndarray, np.ndarray]:
    """Flat filled glyphs of ``text`` lying on the floor: ``(vertices (n, 3) [m], faces (m, 3))`` for
    :class:`meshcat.geometry.TriangularMeshGeometry`, the text's top-left corner at ``(x, y)``, capitals
    about ``height`` [m] tall, read from above with +y up (meshcat has no text object; a texture would
    depend on its UV orientation, plain triangles do not).

    The glyph outlines are matplotlib's ``TextPath`` (DejaVu Sans, bold); outer rings and their holes
    (the inside of an "o") are told apart by containment, and each glyph is triangulated with shapely's
    constrained Delaunay triangulation (GEOS >= 3.10; an empty mesh where it is missing).
    """
    import shapely
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextPath
    from shapely.geometry import Polygon

    if not text.strip() or not hasattr(shapely, "constrained_delaunay_triangles"):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint32)
    path = TextPath((0.0, 0.0), text, size=1.0, prop=FontProperties(family="DejaVu Sans", weight="bold"))
    rings = [Polygon(r) for r in path.to_polygons() if len(r) >= 4]
    rings = [r if r.is_valid else r.buffer(0) for r in rings]
    outer = [r for r in rings if not any(o is not r and o.contains(r) for o in rings)]
    glyphs = [Polygon(o.exterior, [h.exterior for h in rings if h is not o and o.contains(h)]) for o in outer]
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    top = max((g.bounds[3] for g in glyphs), default=1.0)
    scale = height / 0.73  # DejaVu's capital height is about 0.73 of the font size
    for g in glyphs:
        for tri in shapely.constrained_delaunay_triangles(g).geoms:
            xy = np.asarray(tri.exterior.coords)[:3]
            base = sum(len(v) for v in verts)
            verts.append(np.column_stack([x + xy[:, 0] * scale, y + (xy[:, 1] - top) * scale, np.full(3, z)]))
            faces.append(np.array([[base, base + 1, base + 2]], dtype=np.uint32))
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint32)
    return np.vstack(verts), np.vstack(faces)


def cell_name_text(cell: Any) -> str:
    """What a cell shows as its name in every view: ``"c11 [b]"`` (label in brackets), or ``"c12"``."""
    return cell.name + (f" [{cell.label}]" if cell.label else "")


def legend_html(workspace: Workspace, robot_names: Sequence[str]) -> str:
    """A fixed-position HTML legend (``<div id="hiercon-legend">``) for a meshcat page: one swatch per
    cell label (``b (base) cell``...) and per robot, in :mod:`hiercon_mj.palette`'s colours (the video's
    and the figures' legend)."""
    import html

    colours = palette.label_colours(workspace.labels)
    entries = [(colours[lab], f"{palette.label_text(lab)} cell") for lab in sorted(workspace.labels)]
    entries += [(palette.robot_colour(i), r) for i, r in enumerate(robot_names)]
    rows = "".join(f'<div><span style="display:inline-block;width:0.9em;height:0.9em;margin-right:0.4em;'
                   f'vertical-align:-0.1em;background:{c}"></span>{html.escape(text)}</div>' for c, text in entries)
    return ('<div id="hiercon-legend" style="position:fixed;left:10px;top:10px;z-index:10;padding:6px 8px;'
            'background:rgba(255,255,255,0.85);font:12px sans-serif;color:#222;border-radius:4px">'
            f"{rows}</div>")


def polyline(points: np.ndarray, z: float = OVERLAY_Z, *, colour: int | None = None) -> mg.PointsGeometry:
    """``PointsGeometry`` of an ``(n, 2)`` or ``(n, 3)`` point list (z filled in for 2-D), optionally coloured.

    ``colour`` (0xRRGGBB) adds a per-vertex colour attribute (meshcat's ``PointsMaterial`` reads one).
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"`points` must be (n, 2) or (n, 3), got shape {p.shape}")
    if p.shape[1] == 2:
        p = np.column_stack([p, np.full(len(p), z)])
    col = None
    if colour is not None:
        rgb = np.array([(colour >> 16) & 255, (colour >> 8) & 255, colour & 255], dtype=np.float32) / 255
        col = np.tile(rgb[:, None], (1, len(p)))
    return mg.PointsGeometry(p.T.astype(np.float32), color=col)


def segment_box(a: Sequence[float], b: Sequence[float], *, width: float, z: float) -> tuple[mg.Box, np.ndarray]:
    """A flat box from ``a`` to ``b`` (2-D points [m]) of ``width`` [m] at height ``z``, and its transform."""
    a2, b2 = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = b2 - a2
    length = float(np.hypot(*d))
    mid = (a2 + b2) / 2
    return mg.Box([max(length, 1e-6), width, width / 4]), pose_matrix(mid[0], mid[1], math.atan2(d[1], d[0]), z)


class SceneBuilder:
    """Draws the static parts of a run's scene into a meshcat :class:`meshcat.Visualizer`.

    Args:
        vis: the visualizer (any window: a live server or one used only for an HTML export).
        workspace: the run's workspace.
        robot_names: robots, in the run's order (colours of their overlays follow it).
        model: the compiled arena (robots' geometry and cell colours are read from it); ``None`` compiles
            :func:`hiercon_mj.sim.build_arena` for ``workspace`` and ``robot_names``.
    """

    def __init__(self, vis: meshcat.Visualizer, workspace: Workspace, robot_names: Sequence[str], *,
                 model: mujoco.MjModel | None = None) -> None:
        self.vis = vis
        self.workspace = workspace
        self.robots = tuple(robot_names)
        self.model = model if model is not None else compile_arena(workspace, self.robots)
        self.root = vis[ROOT]
        xmin, ymin, xmax, ymax = workspace.bounds
        self.centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
        self.span = max(xmax - xmin, ymax - ymin)

    def colour(self, robot: str) -> int:
        """Overlay colour (0xRRGGBB) of ``robot``."""
        return ROBOT_COLOURS[self.robots.index(robot) % len(ROBOT_COLOURS)]

    def draw_static(self) -> None:
        """Camera, floor, cells and the robots' bodies (at the origin until a pose is set)."""
        v = self.vis
        v["/Grid"].set_property("visible", False)
        v["/Axes"].set_property("visible", False)
        self.root.set_transform(pose_matrix(-self.centre[0], -self.centre[1], 0.0))
        # Camera in meshcat's y-up "rotated" frame: (x, z_world, -y_world) of a point above and south.
        v["/Cameras/default/rotated/<object>"].set_property("position", [0.0, 0.85 * self.span, 0.4 * self.span])
        xmin, ymin, xmax, ymax = self.workspace.bounds
        margin = 0.05 * self.span
        floor_rgba = (0.55, 0.55, 0.58, 1.0)
        fid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        if fid >= 0:
            floor_rgba = tuple(self.model.geom_rgba[fid])
        floor = mg.Box([xmax - xmin + 2 * margin, ymax - ymin + 2 * margin, 0.002])
        self.root["arena/floor"].set_object(floor, _material(floor_rgba))
        self.root["arena/floor"].set_transform(pose_matrix(self.centre[0], self.centre[1], 0.0, -0.001))
        colours = cell_colours(self.model, self.workspace)
        for c in self.workspace.cells:
            shrink = c.center + (c.vertices - c.center) * (1 - 0.01)  # a thin border line between cells
            self.root[f"arena/cells/{c.name}"].set_object(polygon_mesh(shrink, 0.0002), _material(colours[c.name]))
            self.draw_cell_name(c)
        for r in self.robots:
            shapes = robot_shapes(self.model, r)
            for k, shape in enumerate(shapes):
                for suffix, geom, T in shape_objects(shape):
                    node = self.root[f"robots/{r}/g{k}{suffix}"]
                    node.set_object(geom, _material(shape.rgba))
                    node.set_transform(T)
            # A flat disc in the robot's overlay colour under it: the robots share one MJCF model, so this
            # is what tells them apart (and matches their plan / horizon / reference colours).
            radius = 1.35 * max((float(np.hypot(*sh.pose[:2, 3]) + sh.size[0]) for sh in shapes), default=0.025)
            tag = self.root[f"robots/{r}/tag"]
            tag.set_object(mg.Cylinder(0.0008, radius), mg.MeshLambertMaterial(color=self.colour(r), opacity=0.85))
            tag.set_transform(pose_matrix(0.0, 0.0, 0.0, 0.0006) @ _CYL_Y_TO_Z)

    def draw_cell_name(self, cell: Any) -> None:
        """The cell's name (:func:`cell_name_text`) in its upper-left corner, flat on the floor, dark grey
        (node ``arena/names/<cell>``), like the report figure's."""
        v = np.asarray(cell.vertices, float)
        size = float(min(np.ptp(v[:, 0]), np.ptp(v[:, 1])))
        verts, faces = text_mesh(cell_name_text(cell), x=float(v[:, 0].min()) + 0.06 * size,
                                 y=float(v[:, 1].max()) - 0.06 * size, height=0.09 * size)
        if len(faces):
            self.root[f"arena/names/{cell.name}"].set_object(mg.TriangularMeshGeometry(verts, faces),
                                                            mg.MeshBasicMaterial(color=0x444444))

    def draw_plan(self, robot: str, cells: Sequence[str], *, path: str | None = None) -> None:
        """The planned cell path of ``robot`` (cell centres joined by flat segments); replaces the old one."""
        node = self.root[path or f"plan/{robot}"]
        node.delete()
        centres = [self.workspace.cell(c).center for c in cells]
        width = 0.012 * max(self.span, 0.1)
        offset = (self.robots.index(robot) - (len(self.robots) - 1) / 2) * width * 1.2
        for k in range(len(centres) - 1):
            a, b = centres[k], centres[k + 1]
            if np.allclose(a, b):
                continue
            d = (b - a) / np.linalg.norm(b - a)
            n = np.array([-d[1], d[0]]) * offset
            box, T = segment_box(a + n, b + n, width=width, z=OVERLAY_Z / 2)
            node[f"s{k}"].set_object(box, mg.MeshLambertMaterial(color=self.colour(robot), opacity=0.55))
            node[f"s{k}"].set_transform(T)

    def draw_markers(self, robot: str) -> None:
        """The reference marker (a sphere) of ``robot``, hidden until the first reference."""
        r = 0.006 * max(self.span / 0.75, 0.5)
        self.root[f"reference/{robot}"].set_object(
            mg.Sphere(r), mg.MeshLambertMaterial(color=self.colour(robot), opacity=0.9))
        self.root[f"reference/{robot}"].set_property("visible", False)

    def draw_horizon(self, robot: str, points: np.ndarray) -> None:
        """The MPC prediction ``points`` (``(N + 1, 2)`` [m]) of ``robot`` as a line with point markers."""
        node = self.root[f"mpc/{robot}"]
        colour = self.colour(robot)
        node["line"].set_object(mg.Line(polyline(points), mg.LineBasicMaterial(color=colour)))
        node["points"].set_object(mg.Points(polyline(points, colour=colour),
                                            mg.PointsMaterial(size=0.012 * max(self.span, 0.1), color=colour)))
