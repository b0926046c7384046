"""The top-layer transition system S3 of one robot: cells, transitions between neighbours, self-loops."""

from __future__ import annotations

from collections.abc import Callable

import networkx as nx
import numpy as np

from hiercon_mj.planning.workspace import Workspace

#: ``(ci, cj) -> keep?``: the middle layer's veto on a transition (True = keep).
TransitionFilter = Callable[[str, str], bool]


def build_s3(
    workspace: Workspace, *, transition_filter: TransitionFilter | None = None, corners: bool = False
) -> nx.DiGraph:
    """S3 as a ``networkx.DiGraph``.

    Nodes are cell names with attributes ``label`` (str or None) and ``center`` ((2,) m). Edges
    ``(ci, cj)`` exist when the cells share a boundary segment of positive length (a robot can cross
    from one to the other inside the workspace), and for every self-loop ``(ci, ci)`` (staying); each
    edge has ``distance`` = metres between the cells' centres. ``corners=True`` also links cells that
    touch in a point only (the thesis's S3 before its middle layer's filter removes those moves). When
    ``transition_filter`` is given, every edge (self-loops included) it returns False for is left out.
    """
    g = nx.DiGraph()
    for c in workspace.cells:
        g.add_node(c.name, label=c.label, center=c.center)
    names = workspace.names
    n = len(names)
    lo = np.array([c.vertices.min(axis=0) for c in workspace.cells])
    hi = np.array([c.vertices.max(axis=0) for c in workspace.cells])
    # bounding boxes apart cannot touch (skips the geometry for most pairs): broadcasts over blocks of rows;
    # the pairs (i < j) come out row-major, the order of a double loop
    pairs_i, pairs_j = [], []
    for r0 in range(0, n, 256):
        blo, bhi = lo[r0:r0 + 256, None, :], hi[r0:r0 + 256, None, :]
        near = ~(np.any(blo > hi[None, :, :] + 1e-9, axis=2) | np.any(lo[None, :, :] > bhi + 1e-9, axis=2))
        bi, bj = np.nonzero(np.triu(near, k=1 + r0))
        pairs_i.append(bi + r0)
        pairs_j.append(bj)
    ii = np.concatenate(pairs_i) if pairs_i else np.zeros(0, dtype=int)
    jj = np.concatenate(pairs_j) if pairs_j else np.zeros(0, dtype=int)
    if corners:
        linked = [workspace.touching(names[i], names[j]) for i, j in zip(ii, jj, strict=True)]
    else:
        linked = workspace.share_edges(ii, jj)
    neighbours: list[list[int]] = [[] for _ in range(n)]
    for i, j, ok in zip(ii.tolist(), jj.tolist(), linked, strict=True):
        if ok:
            neighbours[i].append(j)
    for i, a in enumerate(names):
        for j in (i, *neighbours[i]):
            b = names[j]
            d = float(np.linalg.norm(workspace.cell(a).center - workspace.cell(b).center))
            for u, v in ((a, b), (b, a)) if a != b else ((a, a),):
                if transition_filter is None or transition_filter(u, v):
                    g.add_edge(u, v, distance=d)
    return g
