"""Workspaces from experiment sections, S3 and the transition filter hook."""

from __future__ import annotations

import pytest

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.planning import build_s3, grid_workspace, workspace_from_config
from hiercon_mj.planning.config import CellConfig, WorkspaceConfig


def test_grid_from_config_matches_thesis_geometry():
    ws = workspace_from_config(WorkspaceConfig(labels={"c11": "b", "c45": "g"}))
    assert len(ws.cells) == 20
    assert ws.cell_at((0.2, 0.6)) == "c31"  # thesis start
    assert ws.label("c11") == "b" and ws.label("c45") == "g"
    assert ws.bounds == pytest.approx((0.0, 0.0, 1.25, 1.0))


def test_grid_label_for_unknown_cell_is_named():
    with pytest.raises(WorkspaceError, match="c99"):
        workspace_from_config(WorkspaceConfig(labels={"c99": "b"}))


@pytest.mark.parametrize("bad", ["B", "b_1", "1b", ""])
def test_bad_label_names(bad):
    with pytest.raises(WorkspaceError, match="not a valid proposition"):
        workspace_from_config(WorkspaceConfig(labels={"c11": bad}))


def _tri_cells():
    # a unit square cut into two triangles and a rectangle next to it
    return (
        CellConfig(name="t1", vertices=((0, 0), (1, 0), (0, 1)), label="b"),
        CellConfig(name="t2", vertices=((1, 1), (0, 1), (1, 0))),
        CellConfig(name="r", vertices=((1, 0), (2, 0), (2, 1), (1, 1)), label="g"),
    )


def test_general_convex_partition():
    ws = workspace_from_config(WorkspaceConfig(type="cells", cells=_tri_cells()))
    assert ws.names == ("t1", "t2", "r")
    g = build_s3(ws)
    assert g.has_edge("t1", "t2") and g.has_edge("t2", "r")
    assert not g.has_edge("t1", "r")  # they share only the corner (1, 0): no crossing without leaving both
    assert build_s3(ws, corners=True).has_edge("t1", "r")  # the thesis's S3 links corners
    assert all(g.has_edge(c, c) for c in ws.names)
    assert ws.label("t1") == "b"


def test_partition_errors_name_cells():
    overlap = (
        CellConfig(name="a", vertices=((0, 0), (1, 0), (1, 1), (0, 1))),
        CellConfig(name="b", vertices=((0.5, 0), (1.5, 0), (1.5, 1), (0.5, 1))),
    )
    with pytest.raises(WorkspaceError, match="'a' and 'b' overlap"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=overlap))
    gap = (
        CellConfig(name="a", vertices=((0, 0), (1, 0), (1, 1), (0, 1))),
        CellConfig(name="b", vertices=((1, 0), (2, 0), (2, 0.5))),
    )
    with pytest.raises(WorkspaceError, match="gap"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=gap))
    with pytest.raises(WorkspaceError, match="lists no cells"):
        workspace_from_config(WorkspaceConfig(type="cells"))
    with pytest.raises(WorkspaceError, match="unknown cell 'zz'"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=_tri_cells(), labels={"zz": "b"}))
    with pytest.raises(WorkspaceError, match="two labels"):
        workspace_from_config(WorkspaceConfig(type="cells", cells=_tri_cells(), labels={"t1": "d"}))
    with pytest.raises(WorkspaceError, match="only read"):
        workspace_from_config(WorkspaceConfig(type="grid", cells=_tri_cells()))


def test_s3_grid_edges_and_distances():
    ws = grid_workspace(4, 5)
    g = build_s3(ws)
    # shared edges (4-neighbourhood) plus self-loops: corner cells 3, border cells 4, interior 5
    assert g.out_degree("c11") == 3 and g.out_degree("c13") == 4 and g.out_degree("c22") == 5
    assert g.edges["c11", "c12"]["distance"] == pytest.approx(0.25)
    assert not g.has_edge("c11", "c22")
    assert g.edges["c11", "c11"]["distance"] == 0.0
    assert not g.has_edge("c11", "c13")
    gc = build_s3(ws, corners=True)  # 8-neighbourhood
    assert gc.out_degree("c11") == 4 and gc.out_degree("c13") == 6 and gc.out_degree("c22") == 9
    assert gc.edges["c11", "c22"]["distance"] == pytest.approx(0.25 * 2**0.5)


def test_transition_filter_hook_removes_edges():
    ws = grid_workspace(2, 2)
    seen = []

    def keep(ci, cj):
        seen.append((ci, cj))
        return not (ci == "c11" and cj == "c12")

    g = build_s3(ws, transition_filter=keep)
    assert not g.has_edge("c11", "c12") and g.has_edge("c12", "c11")
    assert ("c11", "c11") in seen  # self-loops go through the filter too
