"""Workspaces: partitions of a polygonal region (with holes) into labelled convex cells.

A :class:`Workspace` is a tuple of convex :class:`Cell` objects whose interiors are disjoint and whose
union is the workspace's region: a simple polygon, concave or not (an L-shaped room), minus holes
(pillars, obstacles), checked on construction with shapely. Each cell carries at most one atomic
proposition. Grid cells follow the thesis's naming: ``c_ij`` is row ``i`` (counted along y from the
origin) and column ``j`` (along x), both from 1, so ``c11`` has its outer corner at the origin; a grid's
``obstacles`` are cells cut out of it (holes, or notches where they touch the border).
"""

from __future__ import annotations

import dataclasses
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property

import numpy as np
import polytope as pc
import shapely
from scipy.optimize import linprog
from scipy.spatial import ConvexHull
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.planning.config import WorkspaceConfig

#: Geometric tolerance [m] for overlap, coverage and touching tests.
GEOM_TOL = 1e-9
#: Areas below this [m²] count as zero (overlaps, gaps, cells outside the region).
AREA_TOL = 1e-10


def _next(v: np.ndarray) -> np.ndarray:
    """``np.roll(v, -1, axis=0)`` (each vertex's successor), without ``roll``'s overhead."""
    return np.concatenate((v[1:], v[:1]))


@dataclasses.dataclass(frozen=True, eq=False)
class Cell:
    """One convex cell.

    Attributes:
        name: unique name (``"c11"``).
        vertices: ``(k, 2)`` polygon vertices [m], counter-clockwise, no repeats.
        label: the cell's atomic proposition, or ``None``.
    """

    name: str
    vertices: np.ndarray
    label: str | None = None

    @cached_property
    def polytope(self) -> pc.Polytope:
        """H-representation ``{x : A x <= b}`` (polytope package)."""
        return pc.qhull(self.vertices)

    @cached_property
    def polygon(self) -> Polygon:
        """The cell as a shapely polygon."""
        return Polygon(self.vertices)

    @cached_property
    def center(self) -> np.ndarray:
        """``(2,)`` area centroid [m]."""
        v = self.vertices
        x, y = v[:, 0], v[:, 1]
        xs, ys = _next(x), _next(y)
        cross = x * ys - xs * y
        area = cross.sum() / 2.0
        return np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6.0 * area)

    @cached_property
    def area(self) -> float:
        """Area [m²]."""
        v = self.vertices
        return float(0.5 * abs(np.dot(v[:, 0], _next(v[:, 1])) - np.dot(v[:, 1], _next(v[:, 0]))))

    @cached_property
    def halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A (k, 2), b (k,))``: one half-plane ``a · x <= b`` per edge, ``a`` the unit outward normal [m].

        Closed form from the vertices (either orientation), no hull computation: what :meth:`contains`
        tests (``polytope``, built by the polytope package's quickhull, costs about 2 ms per cell)."""
        v = self.vertices
        e = _next(v) - v
        sign = 1.0 if self.signed_area > 0 else -1.0  # counter-clockwise: the outward normal is (ey, -ex)
        n = sign * np.column_stack([e[:, 1], -e[:, 0]])
        length = np.hypot(n[:, 0], n[:, 1])
        keep = length > 0
        A = n[keep] / length[keep, None]
        return A, np.einsum("ij,ij->i", A, v[keep])

    @cached_property
    def signed_area(self) -> float:
        """Shoelace area [m²], positive for counter-clockwise vertices."""
        v = self.vertices
        return float(0.5 * (np.dot(v[:, 0], _next(v[:, 1])) - np.dot(v[:, 1], _next(v[:, 0]))))

    def contains(self, point: Sequence[float], *, tol: float = GEOM_TOL) -> bool:
        """Whether ``point`` (x, y) [m] lies in the closed cell (within ``tol`` m of every edge's line)."""
        A, b = self.halfplanes
        return bool(np.all(A @ np.asarray(point, dtype=float) <= b + tol))

    def __repr__(self) -> str:
        return f"Cell({self.name!r}, label={self.label!r})"


def make_cell(name: str, vertices: Iterable[Sequence[float]], label: str | None = None) -> Cell:
    """A cell from any vertex list: the convex hull, ordered counter-clockwise.

    Raises:
        WorkspaceError: fewer than three non-collinear vertices (the cell is named).
    """
    pts = np.asarray(list(vertices), dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise WorkspaceError(f"cell {name!r} needs at least 3 vertices (x, y), got {pts.tolist()!r}")
    try:
        hull = ConvexHull(pts)
    except Exception as exc:  # qhull raises its own error type for degenerate input
        raise WorkspaceError(f"cell {name!r} is degenerate (zero area): {pts.tolist()!r}") from exc
    if len(hull.vertices) != len(np.unique(pts.round(12), axis=0)):
        raise WorkspaceError(f"cell {name!r} is not convex: vertices {pts.tolist()!r}")
    return Cell(name=name, vertices=pts[hull.vertices], label=label)


class Workspace:
    """A validated partition of a polygonal region (holes allowed) into convex labelled cells.

    Args:
        cells: the cells; names must be unique.
        region: ``(k, 2)`` vertices [m] of the region's outer boundary, in order (concave allowed; a simple
            polygon); default: the convex hull of all cells (so a concave union is reported as a gap).
        holes: polygons [m] cut out of the region (obstacles, pillars), each ``(k, 2)`` vertices in order.

    Raises:
        WorkspaceError: duplicate names, an invalid region (self-intersecting, a hole outside it), a cell
            outside the region or in a hole (named, with the area), overlapping cells (both named), or a
            gap (its area and a point in it).
    """

    def __init__(
        self, cells: Sequence[Cell], *, region: np.ndarray | None = None,
        holes: Sequence[np.ndarray] = (),
    ) -> None:
        if not cells:
            raise WorkspaceError("a workspace needs at least one cell")
        names = [c.name for c in cells]
        if len(set(names)) < len(names):
            counts = Counter(names)
            n = next(n for n in names if counts[n] > 1)
            raise WorkspaceError(f"cell name {n!r} is used twice")
        for c in cells:
            if c.label is not None:
                _check_label(c.label, f"the label of cell {c.name!r}")
        self.cells: tuple[Cell, ...] = tuple(cells)
        self._by_name = {c.name: c for c in self.cells}
        self.explicit_region = region is not None or len(holes) > 0
        if region is None:
            pts = np.concatenate([c.vertices for c in self.cells])
            outer = pts[ConvexHull(pts).vertices]
        else:
            outer = _ring(region, "`region`")
        self.holes: tuple[np.ndarray, ...] = tuple(_ring(h, f"`holes[{i}]`") for i, h in enumerate(holes))
        shape = Polygon(outer, [h for h in self.holes])
        if not shape.is_valid:
            raise WorkspaceError(f"the workspace region is not a valid polygon: {shapely.is_valid_reason(shape)}")
        self.shape: Polygon = orient(shape, sign=1.0)  # exterior counter-clockwise, holes clockwise
        self.region: np.ndarray = np.asarray(self.shape.exterior.coords)[:-1]
        self._check_partition()

    def _check_partition(self) -> None:
        """Cells inside the region, pairwise disjoint interiors, no gap (shapely's vectorised functions: one
        call per test over every cell or candidate pair; the first violation in cell order is reported)."""
        polys = [c.polygon for c in self.cells]
        arr = np.empty(len(polys), dtype=object)
        arr[:] = polys
        outside = shapely.area(shapely.difference(arr, self.shape))
        for k in np.flatnonzero(outside > AREA_TOL)[:1]:
            c, out = self.cells[k], float(outside[k])
            pt = polys[k].difference(self.shape).representative_point()
            raise WorkspaceError(
                f"cell {c.name!r} leaves the workspace region (or lies in a hole): {out:.3g} m² of it is"
                f" outside, e.g. at ({pt.x:.4g}, {pt.y:.4g})"
            )
        tree = shapely.STRtree(polys)
        qi, qj = tree.query(polys, predicate="intersects")
        pair = qi < qj
        qi, qj = qi[pair], qj[pair]
        inter = shapely.intersection(arr[qi], arr[qj])
        shared = shapely.area(inter)
        for k in np.flatnonzero(shared > AREA_TOL)[:1]:
            a, b = self.cells[qi[k]], self.cells[qj[k]]
            raise WorkspaceError(f"cells {a.name!r} and {b.name!r} overlap (shared area {float(shared[k]):.3g} m²)")
        # (i, j) with i < j → (length [m], area [m²]) of the two cells' intersection, for every pair that meets
        # (what :meth:`share_edges` asks, computed here once)
        self._contacts: dict[tuple[int, int], tuple[float, float]] = dict(zip(
            zip(qi.tolist(), qj.tolist(), strict=True),
            zip(shapely.length(inter).tolist(), shared.tolist(), strict=True), strict=True))
        covered = sum(p.area for p in polys)
        if covered < self.shape.area - max(AREA_TOL, 1e-9 * self.shape.area):
            gap = self.shape.difference(shapely.union_all(polys))
            pt = gap.representative_point()
            raise WorkspaceError(
                f"the cells leave a gap: they cover {covered:.6g} m² of the {self.shape.area:.6g} m² workspace"
                f" (uncovered {gap.area:.3g} m², e.g. at ({pt.x:.4g}, {pt.y:.4g})); a region that is not"
                " convex or has holes is given as `workspace.region` / `workspace.holes`"
            )

    @property
    def is_convex(self) -> bool:
        """Whether the region is convex and has no holes (then no walls are needed inside the floor)."""
        return not self.holes and self.shape.convex_hull.area - self.shape.area <= AREA_TOL

    def boundary_rings(self) -> list[np.ndarray]:
        """``(k, 2)`` vertex rings [m] of the region's boundary: the exterior (counter-clockwise), then
        each hole (clockwise), so the region's interior is always on the left of each edge."""
        rings = [self.shape.exterior, *self.shape.interiors]
        return [np.asarray(r.coords)[:-1] for r in rings]

    def shares_edge(self, a: str, b: str, *, tol: float = GEOM_TOL) -> bool:
        """Whether cells ``a`` and ``b`` share a boundary segment of positive length (more than ``tol`` m)."""
        inter = self.cell(a).polygon.intersection(self.cell(b).polygon)
        return bool(inter.length > tol) and inter.area <= AREA_TOL

    def share_edges(self, first: Sequence[int], second: Sequence[int], *, tol: float = GEOM_TOL) -> list[bool]:
        """:meth:`shares_edge` for the cell pairs ``(cells[first[k]], cells[second[k]])`` (indices in cell
        order), from the intersections the partition check computed (shapely, once per pair that meets)."""
        out = []
        for i, j in zip(first, second, strict=True):
            length, area = self._contacts.get((int(i), int(j)) if i < j else (int(j), int(i)), (0.0, 0.0))
            out.append(length > tol and area <= AREA_TOL)
        return out

    # -- queries ---------------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Cell names, in construction order."""
        return tuple(c.name for c in self.cells)

    def cell(self, name: str) -> Cell:
        """The cell called ``name``; ``KeyError`` names it and the known cells."""
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"unknown cell {name!r}; cells: {', '.join(self.names)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def cell_at(self, point: Sequence[float], *, tol: float = GEOM_TOL) -> str | None:
        """Name of the cell containing ``point`` [m] (first in order on a shared edge), or ``None``."""
        for c in self.cells:
            if c.contains(point, tol=tol):
                return c.name
        return None

    @cached_property
    def labels(self) -> frozenset[str]:
        """Every proposition some cell carries."""
        return frozenset(c.label for c in self.cells if c.label is not None)

    def label(self, name: str) -> str | None:
        """The proposition of cell ``name`` (or ``None``)."""
        return self.cell(name).label

    @cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` [m] of the region."""
        lo, hi = self.region.min(axis=0), self.region.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def touching(self, a: str, b: str, *, tol: float = 1e-9) -> bool:
        """Whether the closures of cells ``a`` and ``b`` share at least one point (corners count).

        Exact up to ``tol`` [m]: one feasibility LP over both H-representations.
        """
        pa, pb = self.cell(a).polytope, self.cell(b).polytope
        A = np.vstack([pa.A, pb.A])
        bb = np.concatenate([pa.b, pb.b]) + tol
        res = linprog(np.zeros(2), A_ub=A, b_ub=bb, bounds=[(None, None)] * 2, method="highs")
        return bool(res.status == 0)

    def __repr__(self) -> str:
        return f"Workspace({len(self.cells)} cells, labels={sorted(self.labels)})"


def grid_workspace(
    rows: int,
    cols: int,
    *,
    cell_size: float = 0.25,
    origin: Sequence[float] = (0.0, 0.0),
    labels: Mapping[str, str] | None = None,
    obstacles: Sequence[str] = (),
) -> Workspace:
    """The thesis's grid: ``rows × cols`` square cells ``c_ij`` of edge ``cell_size`` [m].

    ``c_ij`` spans x in origin_x + [(j-1), j]·size and y in origin_y + [(i-1), i]·size. Names use
    ``c{i}{j}`` for grids below 10 × 10 and ``c{i}_{j}`` otherwise. ``obstacles`` names cells that are
    not part of the workspace: the region is the grid's rectangle minus them (holes, or notches on the
    border, e.g. an L-shaped room).

    Raises:
        WorkspaceError: non-positive sizes, a label or an obstacle for a cell the grid does not have, a
            labelled obstacle, or obstacles that split the workspace into pieces.
    """
    if rows < 1 or cols < 1:
        raise WorkspaceError(f"grid needs rows, cols >= 1, got rows={rows!r}, cols={cols!r}")
    if not cell_size > 0:
        raise WorkspaceError(f"`cell_size` must be positive, got {cell_size!r}")
    labels = dict(labels or {})
    sep = "" if rows < 10 and cols < 10 else "_"
    ox, oy = float(origin[0]), float(origin[1])
    cells = []
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            name = f"c{i}{sep}{j}"
            x0, y0 = ox + (j - 1) * cell_size, oy + (i - 1) * cell_size
            verts = np.array([[x0, y0], [x0 + cell_size, y0], [x0 + cell_size, y0 + cell_size], [x0, y0 + cell_size]])
            cells.append(Cell(name=name, vertices=verts, label=labels.pop(name, None)))
    if labels:
        bad = sorted(labels)[0]
        raise WorkspaceError(f"label for unknown cell {bad!r} (grid is {rows} x {cols}: c11 .. c{rows}{sep}{cols})")
    if not obstacles:
        return Workspace(cells)
    by_name = {c.name: c for c in cells}
    for o in obstacles:
        if o not in by_name:
            raise WorkspaceError(
                f"obstacle {o!r} is not a cell of the {rows} x {cols} grid (c11 .. c{rows}{sep}{cols})"
            )
        if by_name[o].label is not None:
            raise WorkspaceError(f"obstacle {o!r} carries label {by_name[o].label!r}; an obstacle is no cell")
    keep = [c for c in cells if c.name not in set(obstacles)]
    if not keep:
        raise WorkspaceError("every cell of the grid is an obstacle")
    free = shapely.union_all([c.polygon for c in keep]).buffer(0)
    if free.geom_type != "Polygon":
        raise WorkspaceError(f"obstacles {list(obstacles)!r} split the grid into {len(free.geoms)} separate pieces")
    free = shapely.simplify(free, 1e-12)
    return Workspace(keep, region=np.asarray(free.exterior.coords)[:-1],
                     holes=[np.asarray(h.coords)[:-1] for h in free.interiors])


def workspace_from_config(config: WorkspaceConfig) -> Workspace:
    """The workspace described by a ``[workspace]`` section.

    ``type = "grid"`` builds :func:`grid_workspace` from ``rows``, ``cols``, ``cell_size``, ``origin`` and
    ``labels`` (cell name → proposition); ``type = "cells"`` builds the explicit convex cells of
    ``[[workspace.cells]]`` (vertices in any order; their convex hull is the cell).

    Raises:
        WorkspaceError: a label for an unknown cell, a label that is not a valid proposition name, grid
            keys mixed with explicit cells, overlapping cells or gaps (the cells are named).
    """
    if config.type == "grid":
        if config.cells:
            raise WorkspaceError("`workspace.cells` is only read when `workspace.type` is 'cells', not 'grid'")
        for cell, lab in config.labels.items():
            _check_label(lab, f"`workspace.labels.{cell}`")
        if config.region or config.holes:
            raise WorkspaceError("`workspace.region` / `workspace.holes` are for type 'cells'; a grid cuts"
                                 " `workspace.obstacles` out of its rectangle")
        return grid_workspace(
            config.rows, config.cols, cell_size=config.cell_size, origin=config.origin, labels=config.labels,
            obstacles=config.obstacles,
        )
    if not config.cells:
        raise WorkspaceError("`workspace.type` is 'cells' but `workspace.cells` lists no cells")
    if config.labels:
        names = {c.name for c in config.cells}
        bad = sorted(set(config.labels) - names)
        if bad:
            raise WorkspaceError(f"`workspace.labels` names unknown cell {bad[0]!r}; cells: {', '.join(sorted(names))}")
    cells = []
    for i, cc in enumerate(config.cells):
        label = cc.label if cc.label is not None else config.labels.get(cc.name)
        if cc.label is not None and cc.name in config.labels and config.labels[cc.name] != cc.label:
            raise WorkspaceError(
                f"cell {cc.name!r} has two labels: {cc.label!r} (cells[{i}]) and {config.labels[cc.name]!r} (labels)"
            )
        if label is not None:
            _check_label(label, f"`workspace.cells[{i}].label`")
        cells.append(make_cell(cc.name, cc.vertices, label))
    if config.obstacles:
        raise WorkspaceError("`workspace.obstacles` is for type 'grid'; explicit cells give `workspace.holes`")
    return Workspace(cells, region=np.asarray(config.region, float) if config.region else None,
                     holes=[np.asarray(h, float) for h in config.holes])


_LABEL = re.compile(r"^[a-z][a-z0-9]*$")

#: Words Spot reads as constants or operators in a formula (never as a proposition).
SPOT_RESERVED: tuple[str, ...] = ("true", "false", "xor", "U", "R", "W", "M", "V", "G", "F", "X")


def _ring(vertices: object, where: str) -> np.ndarray:
    """``(k, 2)`` float vertices of a polygon ring given in order; WorkspaceError names ``where``."""
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
        got = np.asarray(vertices).tolist()
        raise WorkspaceError(f"{where} needs at least 3 vertices (x, y) in order, got {got!r}")
    return v


def _spot_reads_as_proposition(label: str) -> bool:
    """Whether Spot parses ``label`` and ``label_1`` as atomic propositions inside a formula."""
    import spot

    try:
        f = spot.formula(f"({label}) & X ({label}_1)")
    except SyntaxError:
        return False
    return sorted(str(a) for a in spot.atomic_prop_collect(f)) == sorted([label, f"{label}_1"])


def _check_label(label: str, where: str) -> None:
    """Labels are lower-case identifiers without '_' so that ``b_1`` (robot-indexed) stays unambiguous,
    and never words Spot reads as constants or operators."""
    reserved = isinstance(label, str) and (
        label in SPOT_RESERVED or (_LABEL.match(label) is not None and not _spot_reads_as_proposition(label))
    )
    if reserved:
        raise WorkspaceError(
            f"{where} = {label!r} cannot be a proposition: Spot reads {label!r} as a constant or an operator"
            f" ({', '.join(SPOT_RESERVED)}, ...); choose another label"
        )
    if not isinstance(label, str) or not _LABEL.match(label):
        raise WorkspaceError(
            f"{where} = {label!r} is not a valid proposition name (lower-case letters and digits, starting"
            " with a letter; '_' is reserved for robot indices like b_1)"
        )
