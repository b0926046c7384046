"""The planning set-up path (workspace validation, S3, point location, the set cache) after issue 30's cuts.

Oracles, each computed here independently of the code under test:

* S3 is rebuilt by the double loop it replaced (hiercon_mj/planning/s3.py before issue 30: every pair
  ``names[i:]``, bounding boxes, then ``Workspace.shares_edge`` — one shapely intersection per pair — or
  ``Workspace.touching`` for ``corners=True``), and must agree node for node and edge for edge, in insertion
  order and with the same ``distance`` floats;
* a cell's half-planes are checked against the polytope package's own quickhull (``polytope.qhull``, what
  ``Cell.polytope`` builds), and edge sharing against the segment-overlap oracle of
  tests/test_planning_regions.py (``_share_segment``, numpy only);
* the packed set cache (format 2) must round-trip to the arrays a fresh computation gives.
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import polytope as pc
import pytest
from scipy.spatial import ConvexHull
from test_planning_regions import L_CELLS, L_REGION, _share_segment

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.mpc.config import MpcConfig
from hiercon_mj.planning import build_s3, grid_workspace, make_cell, workspace_from_config
from hiercon_mj.planning.config import WorkspaceConfig
from hiercon_mj.planning.workspace import Cell, Workspace
from hiercon_mj.sets import compute_sets, transition_filter_for
from hiercon_mj.sets import workspace_sets as wsets


def _reference_s3(workspace: Workspace, transition_filter=None, corners: bool = False) -> nx.DiGraph:
    """build_s3 as it was before issue 30 (the pairwise loop), the oracle for the vectorised one."""
    g = nx.DiGraph()
    for c in workspace.cells:
        g.add_node(c.name, label=c.label, center=c.center)
    names = workspace.names
    lo = {c.name: c.vertices.min(axis=0) for c in workspace.cells}
    hi = {c.name: c.vertices.max(axis=0) for c in workspace.cells}
    for i, a in enumerate(names):
        for b in names[i:]:
            if a != b:
                if np.any(lo[a] > hi[b] + 1e-9) or np.any(lo[b] > hi[a] + 1e-9):
                    continue
                if not (workspace.touching(a, b) if corners else workspace.shares_edge(a, b)):
                    continue
            d = float(np.linalg.norm(workspace.cell(a).center - workspace.cell(b).center))
            for u, v in ((a, b), (b, a)) if a != b else ((a, a),):
                if transition_filter is None or transition_filter(u, v):
                    g.add_edge(u, v, distance=d)
    return g


def _same_graph(g: nx.DiGraph, ref: nx.DiGraph) -> None:
    assert list(g.nodes) == list(ref.nodes)
    for n in ref.nodes:
        assert g.nodes[n]["label"] == ref.nodes[n]["label"]
        assert np.array_equal(g.nodes[n]["center"], ref.nodes[n]["center"])
    assert list(g.edges(data="distance")) == list(ref.edges(data="distance"))  # order and floats


def _irregular_workspace() -> Workspace:
    """A 3 x 3 grid of unit squares with its vertices jittered (shared corners stay shared): convex
    quadrilaterals of every shape, neighbours across slanted edges, corner contacts."""
    rng = np.random.default_rng(7)
    pts = np.array([[[j, i] for j in range(4)] for i in range(4)], dtype=float)
    pts[1:3, 1:3] += rng.uniform(-0.2, 0.2, size=(2, 2, 2))  # interior vertices only: the border stays square
    cells = [make_cell(f"q{i}{j}", [pts[i, j], pts[i, j + 1], pts[i + 1, j + 1], pts[i + 1, j]])
             for i in range(3) for j in range(3)]
    return Workspace(cells)


@pytest.mark.parametrize("corners", [False, True])
def test_s3_matches_the_pairwise_reference_on_grids_regions_and_irregular_cells(corners):
    cases = [
        grid_workspace(10, 10, labels={"c1_1": "a", "c10_10": "b"}),
        grid_workspace(17, 17),  # 289 cells: more than one block of 256 rows in build_s3's broadcast
        grid_workspace(4, 5, obstacles=("c23", "c34")),  # holes: the region is not the cells' hull
        workspace_from_config(WorkspaceConfig(type="cells", cells=L_CELLS, region=L_REGION)),
        _irregular_workspace(),
    ]
    for ws in cases:
        _same_graph(build_s3(ws, corners=corners), _reference_s3(ws, corners=corners))


def test_s3_with_the_middle_layers_filter_matches_the_reference(tmp_path):
    ws = grid_workspace(4, 5)
    tf = transition_filter_for(ws, MpcConfig(), cache_dir=tmp_path)
    assert tf.removed  # the filter does remove moves (diagonals at least), so the filter path is exercised
    _same_graph(build_s3(ws, transition_filter=tf, corners=True), _reference_s3(ws, tf, corners=True))
    _same_graph(build_s3(ws, transition_filter=tf), _reference_s3(ws, tf))


def test_shared_edges_agree_with_the_segment_oracle():
    ws = _irregular_workspace()
    n = len(ws.cells)
    first, second = zip(*itertools.combinations(range(n), 2), strict=True)
    got = ws.share_edges(first, second)
    want = [_share_segment(ws.cells[i].vertices, ws.cells[j].vertices) for i, j in zip(first, second, strict=True)]
    assert got == want
    assert sum(want) == 12  # a 3 x 3 grid's 6 horizontal + 6 vertical neighbour pairs
    assert ws.share_edges(second, first) == want  # either order


def test_cell_halfplanes_agree_with_polytope_qhull():
    rng = np.random.default_rng(3)
    for _ in range(40):
        pts = rng.normal(size=(7, 2))
        cell = make_cell("x", pts[ConvexHull(pts).vertices])
        q = pc.qhull(cell.vertices)
        A, b = cell.halfplanes
        assert np.allclose(np.linalg.norm(A, axis=1), 1.0)
        # the same half-planes: every qhull row is one of ours (up to rounding), and as many
        assert len(A) == len(q.A)
        for a, bi in zip(q.A, q.b, strict=True):
            k = int(np.argmin(np.linalg.norm(A - a, axis=1)))
            assert np.allclose(A[k], a, atol=1e-12) and abs(b[k] - bi) < 1e-12
        probes = np.vstack([rng.normal(size=(100, 2)) * 1.5,
                            [v + t * (w - v) for v, w in zip(cell.vertices, np.roll(cell.vertices, -1, axis=0),
                                                             strict=True) for t in (0.0, 0.3, 1.0)]])
        reversed_cell = Cell("y", cell.vertices[::-1])  # clockwise vertices: the same cell
        for p in probes:
            want = bool(np.all(q.A @ p <= q.b + 1e-9))
            assert cell.contains(p) == want == reversed_cell.contains(p)


def test_cell_at_on_a_grid_is_the_cell_by_index():
    ws = grid_workspace(10, 10)
    rng = np.random.default_rng(5)
    for x, y in rng.uniform(0.0, 2.5, size=(200, 2)):
        i, j = int(y // 0.25) + 1, int(x // 0.25) + 1
        assert ws.cell_at((x, y)) == f"c{i}_{j}"
    assert ws.cell_at((0.25, 0.25)) == "c1_1"  # a shared corner: the first cell in order
    assert ws.cell_at((2.6, 1.0)) is None


def test_partition_errors_name_the_first_offender():
    sq = lambda x, y: [(x, y), (x + 1, y), (x + 1, y + 1), (x, y + 1)]  # noqa: E731
    with pytest.raises(WorkspaceError, match="cell name 'a' is used twice"):
        Workspace([make_cell("a", sq(0, 0)), make_cell("b", sq(1, 0)), make_cell("b", sq(2, 0)),
                   make_cell("a", sq(3, 0))])
    with pytest.raises(WorkspaceError, match=r"cells 'b' and 'c' overlap \(shared area 0\.5 m²\)"):
        Workspace([make_cell("a", sq(0, 0)), make_cell("b", sq(1, 0)),
                   make_cell("c", [(1.5, 0), (2.5, 0), (2.5, 1), (1.5, 1)]), make_cell("d", sq(2.0, 0))],
                  region=np.array([(0, 0), (3.0, 0), (3.0, 1), (0, 1)], dtype=float))  # c, d overlap too
    with pytest.raises(WorkspaceError, match=r"cell 'b' leaves the workspace region.*0\.5 m²"):
        Workspace([make_cell("a", sq(0, 0)), make_cell("b", sq(1, 0))],
                  region=np.array([(0, 0), (1.5, 0), (1.5, 1), (0, 1)], dtype=float))


def test_packed_set_cache_round_trips_and_is_read_once(tmp_path, monkeypatch):
    ws = grid_workspace(2, 3)
    fresh = compute_sets(ws, MpcConfig(), use_cache=False)
    first = compute_sets(ws, MpcConfig(), cache_dir=tmp_path)
    assert not first.from_cache
    reads = []
    real_read = wsets._read
    monkeypatch.setattr(wsets, "_read", lambda *a: reads.append(a) or real_read(*a))
    wsets._READ.clear()
    a = compute_sets(ws, MpcConfig(), cache_dir=tmp_path)
    b = compute_sets(ws, MpcConfig(), cache_dir=tmp_path)
    assert a.from_cache and b.from_cache and len(reads) == 1  # the second one came from the process's memo
    for s in (a, b):
        assert s.transitions == fresh.transitions and s.methods == fresh.methods
        for c in ws.names:
            for got, want in ((s.eroded_hrep(c), fresh.eroded_hrep(c)), (s.invariant_hrep(c), fresh.invariant_hrep(c))):
                assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
                assert not got[0].flags.writeable  # shared between loads: nobody may change them in place
    a.transitions.clear()  # each load has its own tables
    assert compute_sets(ws, MpcConfig(), cache_dir=tmp_path).transitions == fresh.transitions
    # the file changes on disk (another process rewrote it): read again, not served from the memo
    file = next(tmp_path.glob("sets-*.npz"))
    file.write_bytes(file.read_bytes())
    import os

    st = file.stat()
    os.utime(file, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert compute_sets(ws, MpcConfig(), cache_dir=tmp_path).from_cache and len(reads) == 2
