"""Workspaces that are not convex: L-shaped rooms, holes, obstacles; S3 from shared edges; labels Spot reserves.

Oracles: areas from the shoelace formula on the vertices given here, shared edges from a direct
segment-overlap computation on the cells' vertex lists (numpy, no shapely), grid adjacency from the
cells' indices (|di| + |dj| = 1).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hiercon_mj.errors import SpecError, WorkspaceError
from hiercon_mj.planning import Planner, build_s3, grid_workspace, make_cell, workspace_from_config
from hiercon_mj.planning.config import CellConfig, WorkspaceConfig
from hiercon_mj.planning.workspace import SPOT_RESERVED, Workspace


def _shoelace(v) -> float:
    v = np.asarray(v, float)
    return 0.5 * abs(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(v[:, 1], np.roll(v[:, 0], -1)))


def _share_segment(va, vb, tol=1e-9) -> bool:
    """Some edge of a and some edge of b are collinear and overlap in an interval of positive length."""
    for p, q in zip(va, np.roll(va, -1, axis=0), strict=True):
        d = q - p
        L = np.linalg.norm(d)
        u = d / L
        for r, s in zip(vb, np.roll(vb, -1, axis=0), strict=True):
            cross_r = u[0] * (r - p)[1] - u[1] * (r - p)[0]
            cross_s = u[0] * (s - p)[1] - u[1] * (s - p)[0]
            if abs(cross_r) > tol or abs(cross_s) > tol:
                continue
            t = sorted([float(np.dot(r - p, u)), float(np.dot(s - p, u))])
            if min(L, t[1]) - max(0.0, t[0]) > tol:
                return True
    return False


L_CELLS = (  # an L: a 2 x 1 bar along x and a 1 x 1 square on top of its left end
    CellConfig(name="a", vertices=((0, 0), (1, 0), (1, 1), (0, 1)), label="b"),
    CellConfig(name="b", vertices=((1, 0), (2, 0), (2, 1), (1, 1))),
    CellConfig(name="c", vertices=((0, 1), (1, 1), (1, 2), (0, 2)), label="g"),
)
L_REGION = ((0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2))


def test_l_shaped_region_is_accepted_and_needs_its_region():
    ws = workspace_from_config(WorkspaceConfig(type="cells", cells=L_CELLS, region=L_REGION))
    assert ws.shape.area == pytest.approx(_shoelace(L_REGION))
    assert not ws.is_convex
    # without the region the convex hull is assumed: the notch is a gap, named with a point in it
    with pytest.raises(WorkspaceError, match=r"gap.*0\.5 m².*workspace\.region"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=L_CELLS))
    g = build_s3(ws)
    assert g.has_edge("a", "b") and g.has_edge("a", "c") and not g.has_edge("b", "c")  # b, c: one corner


def test_region_errors_name_the_cell_and_the_gap():
    # a cell sticking out of the region
    out = (*L_CELLS, CellConfig(name="d", vertices=((1, 1), (2, 1), (2, 2), (1, 2))))
    with pytest.raises(WorkspaceError, match=r"cell 'd' leaves the workspace region.*1 m²"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=out, region=L_REGION))
    # a missing cell: the gap is located
    with pytest.raises(WorkspaceError, match=r"gap.*uncovered 1 m², e\.g\. at \(1\.[0-9]*, 0\.[0-9]*\)"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=L_CELLS[:1] + L_CELLS[2:], region=L_REGION))
    # self-intersecting region
    with pytest.raises(WorkspaceError, match="not a valid polygon"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=L_CELLS, region=((0, 0), (2, 2), (2, 0), (0, 2))))
    with pytest.raises(WorkspaceError, match="at least 3 vertices"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=L_CELLS, region=((0, 0), (2, 2))))


def test_room_with_a_pillar_as_explicit_cells_and_a_hole():
    # a 3 x 3 room of unit squares minus the middle one, cut into 8 convex cells
    cells = [CellConfig(name=f"s{i}{j}", vertices=((j, i), (j + 1, i), (j + 1, i + 1), (j, i + 1)))
             for i, j in itertools.product(range(3), range(3)) if (i, j) != (1, 1)]
    hole = ((1, 1), (1, 2), (2, 2), (2, 1))
    square = ((0, 0), (3, 0), (3, 3), (0, 3))
    ws = workspace_from_config(WorkspaceConfig(type="cells", cells=tuple(cells), region=square, holes=(hole,)))
    assert ws.shape.area == pytest.approx(9 - 1)
    assert len(ws.boundary_rings()) == 2
    # a cell inside the hole is refused
    inside = (*cells, CellConfig(name="mid", vertices=hole))
    with pytest.raises(WorkspaceError, match="'mid' leaves the workspace region"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=inside, region=square, holes=(hole,)))
    # without the hole declared, the pillar is a gap
    with pytest.raises(WorkspaceError, match="gap"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=tuple(cells)))


def test_s3_edges_are_exactly_the_shared_segments():
    """A non-grid partition with T-junctions and corner contacts, against the segment-overlap oracle."""
    cells = [
        make_cell("w", [(0, 0), (1, 0), (1, 2), (0, 2)]),
        make_cell("e1", [(1, 0), (2, 0), (2, 1), (1, 1)]),
        make_cell("e2", [(1, 1), (2, 1), (2, 2), (1, 2)]),
        make_cell("t1", [(2, 0), (3, 0), (2, 1)]),
        make_cell("t2", [(3, 0), (3, 2), (2, 2), (2, 1)]),
    ]
    ws = Workspace(cells)
    g = build_s3(ws)
    for a, b in itertools.permutations(ws.names, 2):
        expected = _share_segment(ws.cell(a).vertices, ws.cell(b).vertices)
        assert g.has_edge(a, b) == expected, (a, b)
    assert g.has_edge("w", "e2") and g.has_edge("e1", "t1") and g.has_edge("e2", "t2")
    assert not g.has_edge("e1", "t2") and not g.has_edge("t1", "e2")  # one point each


def test_grid_with_obstacles_is_holed_and_s3_goes_around():
    ws = grid_workspace(4, 4, obstacles=("c22", "c23", "c44"), labels={"c11": "b", "c33": "g"})
    assert "c22" not in ws and len(ws.cells) == 13
    assert ws.shape.area == pytest.approx(0.25**2 * 13)
    assert len(ws.shape.interiors) == 1  # c22, c23: a hole; c44: a notch in the border
    g = build_s3(ws)
    idx = {c: (int(c[1]), int(c[2])) for c in ws.names}
    for a, b in itertools.permutations(ws.names, 2):
        (i, j), (k, m) = idx[a], idx[b]
        assert g.has_edge(a, b) == (abs(i - k) + abs(j - m) == 1), (a, b)
    plan = Planner(ws, ["r"], "G F b & G F g").plan(("c21",))
    # around the hole: c21 c11 ... the shortest closed walk b <-> g avoiding c22, c23 (4 moves each way)
    assert all(c not in ("c22", "c23", "c44") for c in plan.robots["r"].run)
    with pytest.raises(WorkspaceError, match="obstacle 'c55'"):
        grid_workspace(4, 4, obstacles=("c55",))
    with pytest.raises(WorkspaceError, match="carries label 'b'"):
        grid_workspace(4, 4, obstacles=("c11",), labels={"c11": "b"})
    with pytest.raises(WorkspaceError, match="separate pieces"):
        grid_workspace(3, 3, obstacles=("c12", "c22", "c32"))


@pytest.mark.parametrize("label", SPOT_RESERVED)
def test_labels_spot_reads_as_constants_or_operators_are_refused(label):
    with pytest.raises(WorkspaceError, match=f"{label!r}.*Spot reads"):
        workspace_from_config(WorkspaceConfig(labels={"c11": label}))
    with pytest.raises(WorkspaceError, match=f"{label!r}.*Spot reads"):
        grid_workspace(2, 2, labels={"c11": label})
    with pytest.raises(WorkspaceError, match=f"{label!r}"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=(
            CellConfig(name="a", vertices=((0, 0), (1, 0), (1, 1), (0, 1)), label=label),)))


def test_ordinary_labels_still_work_and_unknown_propositions_are_named():
    ws = grid_workspace(2, 2, labels={"c11": "home", "c22": "t"})
    assert ws.labels == {"home", "t"}
    with pytest.raises(SpecError, match="'goal'"):
        Planner(ws, ["r"], "G F goal")


def test_arena_walls_stand_where_the_region_ends_and_stop_a_robot():
    import mujoco
    from dm_control import mjcf

    from hiercon_mj.sim.arena import WALL_THICKNESS, build_arena, wall_boxes

    ws = grid_workspace(3, 4, obstacles=("c22",))  # a pillar: the hole x in [0.25, 0.5], y in [0.25, 0.5]
    boxes = wall_boxes(ws)
    assert len(boxes) == 4 + 4  # the rectangle's four sides and the pillar's four
    hole_lo, hole_hi = np.array([0.25, 0.25]), np.array([0.5, 0.5])
    for centre, half, _ in boxes:
        c = centre[:2]
        in_hole = np.all(c > hole_lo - 1e-9) and np.all(c < hole_hi + 1e-9)
        outside = not (np.all(c > 0) and np.all(c < [1.0, 0.75]))
        assert in_hole or outside  # every wall stands just outside the region
        assert half[1] == pytest.approx(WALL_THICKNESS / 2)
    physics = mjcf.Physics.from_mjcf_model(build_arena(ws, ["r"], poses={"r": (0.125, 0.375, 0.0)}))
    m, d = physics.model.ptr, physics.data.ptr
    assert sum(1 for i in range(m.ngeom) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "")
               .startswith("wall_")) == 8
    d.ctrl[:] = 60.0  # straight ahead (+x), into the pillar
    mujoco.mj_step(m, d, nstep=1500)
    x = d.sensordata[0]
    assert x < 0.25  # stopped by the pillar's wall (without it the robot would be past x = 0.5)
    free = mjcf.Physics.from_mjcf_model(build_arena(ws, ["r"], poses={"r": (0.125, 0.375, 0.0)}, walls=False))
    free.data.ptr.ctrl[:] = 60.0
    mujoco.mj_step(free.model.ptr, free.data.ptr, nstep=1500)
    assert free.data.ptr.sensordata[0] > 0.5
    # a convex workspace keeps an open floor
    plain = mjcf.Physics.from_mjcf_model(build_arena(grid_workspace(2, 2), ["r"])).model.ptr
    assert not any((mujoco.mj_id2name(plain, mujoco.mjtObj.mjOBJ_GEOM, i) or "").startswith("wall_")
                   for i in range(plain.ngeom))


def test_room_l_pillar_experiment_plans_around_the_pillar_and_has_walls():
    from pathlib import Path

    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.sim.arena import wall_boxes
    from hiercon_mj.spec import evaluate

    exp = load_experiment(Path(__file__).resolve().parents[1] / "experiments" / "room_l_pillar.toml")
    ws = workspace_from_config(exp.workspace)
    assert not ws.is_convex and len(ws.shape.interiors) == 1  # the pillar c33
    assert ws.shape.area == pytest.approx(0.25**2 * (25 - 5))
    assert len(wall_boxes(ws)) == 6 + 4  # the L's six sides, the pillar's four
    planner = Planner.from_config(ws, exp.spec, exp.planning, [r.name for r in exp.robots])
    plan = planner.plan(planner.experiment_start(exp))
    assert evaluate(plan.formula, plan.word.prefix, plan.word.cycle)
    used = {c for r in plan.robots.values() for c in r.run}
    assert not used & {"c33", "c44", "c45", "c54", "c55"}
