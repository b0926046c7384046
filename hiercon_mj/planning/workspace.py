"""Workspaces: partitions of a planar region into labelled convex cells.

A :class:`Workspace` is a tuple of :class:`Cell` objects whose interiors are disjoint and whose union is
the workspace's region (checked on construction). Each cell carries at most one atomic proposition.
Grid cells follow the thesis's naming: ``c_ij`` is row ``i`` (counted along y from the origin) and
column ``j`` (along x), both from 1, so ``c11`` has its outer corner at the origin.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property

import numpy as np
import polytope as pc
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.planning.config import WorkspaceConfig

#: Geometric tolerance [m] for overlap, coverage and touching tests.
GEOM_TOL = 1e-9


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
    def center(self) -> np.ndarray:
        """``(2,)`` area centroid [m]."""
        v = self.vertices
        x, y = v[:, 0], v[:, 1]
        xs, ys = np.roll(x, -1), np.roll(y, -1)
        cross = x * ys - xs * y
        area = cross.sum() / 2.0
        return np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6.0 * area)

    @cached_property
    def area(self) -> float:
        """Area [m²]."""
        v = self.vertices
        return float(0.5 * abs(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(v[:, 1], np.roll(v[:, 0], -1))))

    def contains(self, point: Sequence[float], *, tol: float = GEOM_TOL) -> bool:
        """Whether ``point`` (x, y) [m] lies in the closed cell (within ``tol`` m)."""
        p = self.polytope
        return bool(np.all(p.A @ np.asarray(point, dtype=float) <= p.b + tol))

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
    """A validated partition of the plane into convex labelled cells.

    Args:
        cells: the cells; names must be unique.
        region: ``(k, 2)`` vertices of the convex region the cells must cover exactly; default: the
            convex hull of all cells (so a concave union is reported as a gap).

    Raises:
        WorkspaceError: duplicate names, overlapping cells (names both), or a gap (the uncovered area).
    """

    def __init__(self, cells: Sequence[Cell], *, region: np.ndarray | None = None) -> None:
        if not cells:
            raise WorkspaceError("a workspace needs at least one cell")
        names = [c.name for c in cells]
        for n in names:
            if names.count(n) > 1:
                raise WorkspaceError(f"cell name {n!r} is used twice")
        self.cells: tuple[Cell, ...] = tuple(cells)
        self._by_name = {c.name: c for c in self.cells}
        pts = np.concatenate([c.vertices for c in self.cells]) if region is None else np.asarray(region, float)
        self.region: np.ndarray = pts[ConvexHull(pts).vertices]
        self._check_partition()

    def _check_partition(self) -> None:
        for i, a in enumerate(self.cells):
            for b in self.cells[i + 1 :]:
                inter = a.polytope.intersect(b.polytope)
                if pc.volume(inter) > 1e-10 if not pc.is_empty(inter) else False:
                    raise WorkspaceError(
                        f"cells {a.name!r} and {b.name!r} overlap (shared area {pc.volume(inter):.3g} m²)"
                    )
        region_area = Cell("region", self.region).area
        covered = sum(c.area for c in self.cells)
        if covered < region_area * (1 - 1e-9) - 1e-12:
            raise WorkspaceError(
                f"the cells leave a gap: they cover {covered:.6g} m² of the {region_area:.6g} m² workspace"
            )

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
) -> Workspace:
    """The thesis's grid: ``rows × cols`` square cells ``c_ij`` of edge ``cell_size`` [m].

    ``c_ij`` spans x in origin_x + [(j-1), j]·size and y in origin_y + [(i-1), i]·size. Names use
    ``c{i}{j}`` for grids below 10 × 10 and ``c{i}_{j}`` otherwise.

    Raises:
        WorkspaceError: non-positive sizes, or a label for a cell the grid does not have.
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
    return Workspace(cells)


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
        return grid_workspace(
            config.rows, config.cols, cell_size=config.cell_size, origin=config.origin, labels=config.labels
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
    return Workspace(cells)


_LABEL = re.compile(r"^[a-z][a-z0-9]*$")


def _check_label(label: str, where: str) -> None:
    """Labels are lower-case identifiers without '_' so that ``b_1`` (robot-indexed) stays unambiguous."""
    if not isinstance(label, str) or not _LABEL.match(label):
        raise WorkspaceError(
            f"{where} = {label!r} is not a valid proposition name (lower-case letters and digits, starting"
            " with a letter; '_' is reserved for robot indices like b_1)"
        )
