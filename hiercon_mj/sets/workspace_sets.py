"""All middle-layer sets of one workspace, the S3 transition filter, and their disk cache.

:func:`compute_sets` gives, for every cell ``p``: the eroded cell ``p ⊖ B_δ`` (2-D), the maximal control
invariant set ``C_p`` (4-D); and for every pair of touching cells (and every stay ``(p, p)``) whether the
middle layer can perform the transition, with the reason when it cannot:

* the union ``p_i ∪ p_j`` is not convex (diagonal neighbours): the MPC's tube ``(p_i ∪ p_j) ⊖ B_δ`` is not
  a polytope, so the transition is removed;
* otherwise ``C_pi ⊆ R_N(C_pj)`` is checked exactly (one LP per vertex of ``C_pi``,
  :func:`hiercon_mj.sets.reach.check_inclusion`);
* a stay ``(p, p)`` is feasible because ``C_p`` is control invariant (tested separately).

Dynamics and constraints are invariant under translating positions, so each check is computed once per
translation class (all cells of a uniform grid share one invariant set, and the pairs share one check
per direction); results are exact either way.

The result is cached on disk under a key hashing everything it depends on: cell names and vertices,
T, N, v_max, dv_max, δ and the source of this package. The cache folder is ``cache_dir``, else
``$HIERCON_CACHE``, else the user cache folder (``$XDG_CACHE_HOME/hiercon_mj`` on Linux, see
:func:`default_cache_dir`); writes are atomic and an unreadable file is recomputed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import polytope as pc

from hiercon_mj.errors import WorkspaceError
from hiercon_mj.planning.workspace import Cell, Workspace
from hiercon_mj.sets.hpoly import HPoly, chebyshev_center, erode_linf, hull_2d, hull_area_2d, minimal, to_polytope
from hiercon_mj.sets.invariant import maximal_invariant
from hiercon_mj.sets.params import SetParams, SetParamsLike
from hiercon_mj.sets.reach import check_inclusion

#: Bump when the cached format changes (the source hash covers algorithm changes).
CACHE_FORMAT = 1

log = logging.getLogger("hiercon_mj.sets")

_SOURCES = ("hpoly.py", "invariant.py", "reach.py", "dynamics.py", "workspace_sets.py")  # not params.py: a
# type with the same five numbers; the cache key holds their values


def default_cache_dir() -> Path:
    """``$HIERCON_CACHE`` if set, else the user cache folder of ``hiercon_mj`` (:func:`platformdirs.user_cache_dir`:
    ``$XDG_CACHE_HOME/hiercon_mj``, by default ``~/.cache/hiercon_mj``, on Linux; ``~/Library/Caches/hiercon_mj``
    on macOS; ``%LOCALAPPDATA%\\hiercon_mj\\Cache`` on Windows)."""
    env = os.environ.get("HIERCON_CACHE")
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir("hiercon_mj", appauthor=False))


def _source_hash() -> str:
    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in _SOURCES:
        h.update((here / name).read_bytes())
    return h.hexdigest()


def cache_key(workspace: Workspace, config: SetParams | SetParamsLike) -> str:
    """Hex digest of everything the sets depend on (changing any of it gives a new key)."""
    config = SetParams.of(config)
    payload = {
        "format": CACHE_FORMAT,
        "source": _source_hash(),
        "cells": [[c.name, np.round(c.vertices, 12).tolist()] for c in workspace.cells],
        "period": config.period,
        "horizon": config.horizon,
        "v_max": config.v_max,
        "dv_max": config.dv_max,
        "delta": config.delta,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class TransitionInfo:
    """Whether ``(ci, cj)`` is feasible for the middle layer, and why not (empty when feasible)."""

    feasible: bool
    reason: str


class WorkspaceSets:
    """The middle layer's sets of one workspace for one :class:`SetParams` (built by :func:`compute_sets`).

    Attributes:
        config: the :class:`SetParams` they were computed for.
        eroded: ``{cell: p ⊖ B_δ}`` 2-D :class:`polytope.Polytope` [m].
        invariant: ``{cell: C_p}`` 4-D :class:`polytope.Polytope` over ``(px, py, vx, vy)``.
        methods: ``{cell: how C_p was computed}``.
        transitions: ``{(ci, cj): TransitionInfo}`` for touching pairs and stays.
        compute_time_s: wall time [s] of the computation that produced these sets (also when loaded
            from the cache); ``from_cache`` says whether this object was loaded.
    """

    def __init__(self, workspace: Workspace, config: SetParams, eroded: dict[str, HPoly],
                 invariant: dict[str, HPoly], methods: dict[str, str],
                 transitions: dict[tuple[str, str], TransitionInfo], *, compute_time_s: float,
                 from_cache: bool = False, key: str = "",
                 tubes: dict[tuple[str, str], HPoly | str] | None = None) -> None:
        self.workspace = workspace
        self.config = config
        self._eroded = eroded
        self._invariant = invariant
        self.methods = methods
        self.transitions = transitions
        self.compute_time_s = compute_time_s
        self.from_cache = from_cache
        self.key = key
        self.eroded = {n: to_polytope(*eroded[n]) for n in workspace.names}
        self.invariant = {n: to_polytope(*invariant[n]) for n in workspace.names}
        # (ci, cj) -> tube, or the WorkspaceError message when there is none (computed once either way)
        self._tubes: dict[tuple[str, str], HPoly | str] = dict(tubes or {})
        self._tube_memo: dict[bytes, HPoly | str] = {}

    # -- raw H-representations --------------------------------------------------------------------
    def eroded_hrep(self, cell: str) -> HPoly:
        """``(A (m, 2), b (m,))`` of ``cell ⊖ B_δ``."""
        self.workspace.cell(cell)
        return self._eroded[cell]

    def invariant_hrep(self, cell: str) -> HPoly:
        """``(A (m, 4), b (m,))`` of ``C_cell`` (minimal)."""
        self.workspace.cell(cell)
        return self._invariant[cell]

    def tube_hrep(self, ci: str, cj: str) -> HPoly:
        """``(A, b)`` of ``(p_i ∪ p_j) ⊖ B_δ``.

        Raises:
            WorkspaceError: the cells do not touch or their union is not convex (both named).
        """
        key = (ci, cj)
        if key not in self._tubes:
            self._tubes[key] = _tube_or_reason(self.workspace, ci, cj, self.config.delta, self._tube_memo)
        tube = self._tubes[key]
        if isinstance(tube, str):
            raise WorkspaceError(tube)
        return tube

    def tube(self, ci: str, cj: str) -> pc.Polytope:
        """``(p_i ∪ p_j) ⊖ B_δ`` as a 2-D polytope (see :meth:`tube_hrep` for errors)."""
        return to_polytope(*self.tube_hrep(ci, cj))

    def target(self, cell: str) -> np.ndarray:
        """``(4,)`` MPC target for ``cell``: centre of ``cell ⊖ B_δ`` with zero velocity.

        The position projection of ``C_p`` is ``p ⊖ B_δ`` (every position there is invariant at rest), so
        this is the centre of ``C_p`` the thesis names.
        """
        A, b = self.eroded_hrep(cell)
        verts = pc.extreme(pc.Polytope(A, b))
        c = _polygon_centroid(verts)
        return np.array([c[0], c[1], 0.0, 0.0])

    def in_invariant(self, cell: str, state: np.ndarray, *, tol: float = 1e-6) -> bool:
        """Whether ``state`` (4,) = (px, py, vx, vy) lies in ``C_cell`` within ``tol`` [m, m/s]."""
        A, b = self.invariant_hrep(cell)
        return bool(np.max(A @ np.asarray(state, dtype=float) - b) <= tol)

    # -- transitions ------------------------------------------------------------------------------
    def info(self, ci: str, cj: str) -> TransitionInfo:
        """Feasibility and reason for ``(ci, cj)``; pairs that do not touch are infeasible."""
        self.workspace.cell(ci)
        self.workspace.cell(cj)
        if (ci, cj) in self.transitions:
            return self.transitions[(ci, cj)]
        return TransitionInfo(False, f"cells {ci!r} and {cj!r} do not touch (not adjacent)")

    def feasible(self, ci: str, cj: str) -> bool:
        """Whether the middle layer can perform ``ci → cj`` from anywhere in ``C_ci`` within N steps."""
        return self.info(ci, cj).feasible

    def reason(self, ci: str, cj: str) -> str:
        """Why ``(ci, cj)`` is infeasible (empty string when it is feasible)."""
        return self.info(ci, cj).reason

    @property
    def removed(self) -> list[tuple[str, str, str]]:
        """``[(ci, cj, reason)]`` of every touching pair the middle layer cannot perform (sorted)."""
        return sorted((a, b, t.reason) for (a, b), t in self.transitions.items() if not t.feasible)

    def __repr__(self) -> str:
        n_ok = sum(t.feasible for t in self.transitions.values())
        return (f"WorkspaceSets({len(self.workspace.cells)} cells, {n_ok}/{len(self.transitions)} transitions "
                f"feasible, from_cache={self.from_cache})")


class TransitionFilter:
    """S3 transition filter: ``filter(ci, cj) -> bool`` (True = keep); ``.removed`` lists the others."""

    def __init__(self, sets: WorkspaceSets) -> None:
        self.sets = sets
        self.removed: list[tuple[str, str, str]] = sets.removed

    def __call__(self, ci: str, cj: str) -> bool:
        return self.sets.feasible(ci, cj)

    def __repr__(self) -> str:
        return f"TransitionFilter({len(self.removed)} removed)"


def transition_filter_for(workspace: Workspace, params: SetParams | SetParamsLike, *,
                          cache_dir: str | Path | None = None) -> TransitionFilter:
    """The S3 transition filter of ``workspace`` for ``params`` (sets from :func:`compute_sets`)."""
    return TransitionFilter(compute_sets(workspace, params, cache_dir=cache_dir))


def compute_sets(workspace: Workspace, params: SetParams | SetParamsLike, *, cache_dir: str | Path | None = None,
                 use_cache: bool = True) -> WorkspaceSets:
    """Every cell's eroded and invariant set and every transition's feasibility, cached on disk.

    Args:
        workspace: the partition.
        params: T, N, v_max, dv_max, δ (:class:`SetParams`, or any config with those attributes, e.g.
            ``MpcConfig``, whose weights do not affect the sets).
        cache_dir: cache folder (default :func:`default_cache_dir`).
        use_cache: False to neither read nor write the cache.

    Raises:
        WorkspaceError: a cell vanishes under erosion by δ (named, with its size).
    """
    sp = SetParams.of(params)
    key = cache_key(workspace, sp)
    path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    file = path / f"sets-{key[:32]}.npz"
    if use_cache:
        loaded = _load(file, workspace, sp, key)
        if loaded is not None:
            return loaded
    t0 = time.perf_counter()
    eroded, invariant, methods = _cell_sets(workspace, sp)
    tubes: dict[tuple[str, str], HPoly | str] = {}
    transitions = _transitions(workspace, sp, eroded, invariant, tubes)
    sets = WorkspaceSets(workspace, sp, eroded, invariant, methods, transitions,
                         compute_time_s=time.perf_counter() - t0, key=key, tubes=tubes)
    if use_cache:
        _save(file, sets)
    return sets


# -- computation ------------------------------------------------------------------------------------
def _polygon_centroid(verts: np.ndarray) -> np.ndarray:
    c = verts.mean(axis=0)
    order = np.argsort(np.arctan2(verts[:, 1] - c[1], verts[:, 0] - c[0]))
    v = verts[order]
    x, y = v[:, 0], v[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    area = cross.sum() / 2.0
    return np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6.0 * area)


def _shift(P: HPoly, d: np.ndarray) -> HPoly:
    """``P + (d, 0)``: translate the position coordinates of a 2-D or 4-D polytope by ``d`` (2,)."""
    A, b = P
    return A, b + A[:, :2] @ d


def _class_key(*polys: HPoly) -> bytes:
    h = hashlib.sha256()
    for A, b in polys:
        # rows in canonical order (qhull orders facets differently for translated copies); +0.0 folds -0.0
        M = np.round(np.hstack([A, b[:, None]]), 8) + 0.0
        h.update(M[np.lexsort(M.T[::-1])].tobytes())
        h.update(b"|")
    return h.digest()


def _cell_sets(workspace: Workspace, cfg: SetParams) -> tuple[dict[str, HPoly], dict[str, HPoly], dict[str, str]]:
    eroded: dict[str, HPoly] = {}
    invariant: dict[str, HPoly] = {}
    methods: dict[str, str] = {}
    memo: dict[bytes, tuple[HPoly, str]] = {}
    for cell in workspace.cells:
        if not _nonempty_erosion(cell, cfg):
            raise WorkspaceError(f"cell {cell.name!r} vanishes when eroded by delta = {cfg.delta} m "
                                 f"(area {cell.area:.4g} m²); use a smaller `mpc.delta`")
        K = minimal(*erode_linf(*hull_2d(cell.vertices), cfg.delta))
        eroded[cell.name] = K
        c = cell.center
        local = _shift(K, -c)
        k = _class_key(local)
        if k not in memo:
            try:
                memo[k] = maximal_invariant(local, period=cfg.period, v_max=cfg.v_max, dv_max=cfg.dv_max)
            except ValueError as exc:
                raise WorkspaceError(f"cell {cell.name!r}: no control invariant set ({exc})") from exc
        C_local, method = memo[k]
        invariant[cell.name] = _shift(C_local, c)
        methods[cell.name] = method
    return eroded, invariant, methods


def _nonempty_erosion(cell: Cell, cfg: SetParams) -> bool:
    A, b = erode_linf(*hull_2d(cell.vertices), cfg.delta)
    try:
        _, r = chebyshev_center(A, b)
    except ValueError:
        return False
    return r > 1e-9


def _bbox_touch(workspace: Workspace, ci: str, cj: str, tol: float = 1e-9) -> bool:
    a, b = workspace.cell(ci).vertices, workspace.cell(cj).vertices
    return bool(np.all(a.min(axis=0) <= b.max(axis=0) + tol) and np.all(b.min(axis=0) <= a.max(axis=0) + tol))


def _union_convex(workspace: Workspace, ci: str, cj: str) -> bool:
    """Whether ``p_i ∪ p_j`` is convex: for two cells with disjoint interiors, iff the hull adds no area."""
    a, b = workspace.cell(ci), workspace.cell(cj)
    area = hull_area_2d(np.vstack([a.vertices, b.vertices]))
    return abs(area - a.area - b.area) <= 1e-9 * max(1.0, a.area + b.area)


def _tube(workspace: Workspace, ci: str, cj: str, delta: float) -> HPoly:
    """``(p_i ∪ p_j) ⊖ B_δ`` (minimal H-rep); raises WorkspaceError (cells named) when there is none."""
    tube = _tube_or_reason(workspace, ci, cj, delta, None)
    if isinstance(tube, str):
        raise WorkspaceError(tube)
    return tube


def _tube_or_reason(workspace: Workspace, ci: str, cj: str, delta: float,
                    memo: dict[bytes, HPoly | str] | None) -> HPoly | str:
    """The tube of ``(ci, cj)``, or the reason there is none.

    ``memo`` shares results between translated copies of the same pair of cells (key: both cells'
    vertices relative to ``ci``'s centre, rounded to 1e-12 m, and δ); the tube is shifted back, so the
    result is the same as without the memo.
    """
    a, b = workspace.cell(ci), workspace.cell(cj)
    c = a.center
    key = None
    if memo is not None:
        h = hashlib.sha256(np.round([delta], 15).tobytes())
        for verts in (a.vertices, b.vertices) if ci != cj else (a.vertices,):
            h.update((np.round(verts - c, 12) + 0.0).tobytes())
            h.update(b"|")
        key = h.digest()
        if key in memo:
            hit = memo[key]
            if isinstance(hit, str):
                return hit.replace("{ci}", repr(ci)).replace("{cj}", repr(cj))
            return _shift(hit, c)
    local: HPoly | str
    if ci == cj:
        local = minimal(*erode_linf(*hull_2d(a.vertices - c), delta))
    elif not workspace.touching(ci, cj):
        local = "cells {ci} and {cj} do not touch: no tube (p_i ∪ p_j) ⊖ B_δ"
    elif not _union_convex(workspace, ci, cj):
        local = ("the union of cells {ci} and {cj} is not convex (diagonal neighbours): "
                 "(p_i ∪ p_j) ⊖ B_δ is not a polytope")
    else:
        local = minimal(*erode_linf(*hull_2d(np.vstack([a.vertices, b.vertices]) - c), delta))
    if memo is not None and key is not None:
        memo[key] = local
    if isinstance(local, str):
        return local.replace("{ci}", repr(ci)).replace("{cj}", repr(cj))
    return _shift(local, c)


def _transitions(workspace: Workspace, cfg: SetParams, eroded: dict[str, HPoly],
                 invariant: dict[str, HPoly],
                 tubes: dict[tuple[str, str], HPoly | str]) -> dict[tuple[str, str], TransitionInfo]:
    """Feasibility of every stay and touching pair; fills ``tubes`` with the tubes it computed."""
    out: dict[tuple[str, str], TransitionInfo] = {}
    memo: dict[bytes, tuple[bool, np.ndarray | None, int]] = {}
    tube_memo: dict[bytes, HPoly | str] = {}
    names = workspace.names
    for ci in names:
        out[(ci, ci)] = TransitionInfo(True, "")
        for cj in names:
            if cj == ci or not _bbox_touch(workspace, ci, cj) or not workspace.touching(ci, cj):
                continue
            tube = _tube_or_reason(workspace, ci, cj, cfg.delta, tube_memo)
            tubes[(ci, cj)] = tube
            if isinstance(tube, str):  # touching (checked above), so: the union is not convex
                out[(ci, cj)] = TransitionInfo(
                    False, f"union of {ci} and {cj} is not convex (diagonal neighbours): the tube "
                           "(p_i ∪ p_j) ⊖ B_δ is not a polytope")
                continue
            c = workspace.cell(ci).center
            local = (_shift(invariant[ci], -c), _shift(tube, -c), _shift(invariant[cj], -c))
            k = _class_key(*local)
            if k not in memo:
                r = check_inclusion(*local, period=cfg.period, horizon=cfg.horizon, v_max=cfg.v_max,
                                    dv_max=cfg.dv_max)
                memo[k] = (r.ok, r.failing_vertex, r.num_vertices)
            ok, vertex, nv = memo[k]
            if ok:
                out[(ci, cj)] = TransitionInfo(True, "")
            else:
                x = vertex.copy()
                x[:2] += c
                out[(ci, cj)] = TransitionInfo(
                    False, f"C_{ci} ⊄ R_{cfg.horizon}(C_{cj}): from vertex "
                           f"({', '.join(f'{v:.4g}' for v in x)}) of C_{ci} ({nv} vertices) no input "
                           f"with |u| <= {cfg.dv_max} reaches C_{cj} in {cfg.horizon} steps inside "
                           f"({ci} ∪ {cj}) ⊖ B_δ")
    return out


# -- cache ------------------------------------------------------------------------------------------
def _save(file: Path, sets: WorkspaceSets) -> None:
    """Atomic write (temp file in the same folder, then rename); a failure to write is logged, not fatal
    (the sets are correct either way; only the next run has to recompute them)."""
    arrays: dict[str, np.ndarray] = {}
    for n in sets.workspace.names:
        arrays[f"eA:{n}"], arrays[f"eb:{n}"] = sets._eroded[n]
        arrays[f"iA:{n}"], arrays[f"ib:{n}"] = sets._invariant[n]
    meta = {
        "key": sets.key,
        "methods": sets.methods,
        "transitions": [[a, b, t.feasible, t.reason] for (a, b), t in sets.transitions.items()],
        "compute_time_s": sets.compute_time_s,
    }
    arrays["meta"] = np.array(json.dumps(meta))
    tmp: str | None = None
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=file.name, suffix=".tmp", dir=file.parent)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, file)
    except OSError as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        log.warning("could not write the set cache %s: %s (the sets will be recomputed next time)", file, exc)


def _load(file: Path, workspace: Workspace, cfg: SetParams, key: str) -> WorkspaceSets | None:
    """The cached sets, or ``None`` when the file is missing, unreadable, or for another key."""
    if not file.is_file():
        return None
    try:
        with np.load(file, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta["key"] != key:
                return None
            eroded = {n: (data[f"eA:{n}"], data[f"eb:{n}"]) for n in workspace.names}
            invariant = {n: (data[f"iA:{n}"], data[f"ib:{n}"]) for n in workspace.names}
        transitions = {(a, b): TransitionInfo(bool(ok), str(r)) for a, b, ok, r in meta["transitions"]}
        methods = {str(k): str(v) for k, v in meta["methods"].items()}
        if set(methods) != set(workspace.names):
            return None
        return WorkspaceSets(workspace, cfg, eroded, invariant, methods, transitions,
                             compute_time_s=float(meta["compute_time_s"]), from_cache=True, key=key)
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        # a corrupt, truncated or foreign file: recompute (and overwrite)
        log.info("set cache %s unreadable (%s: %s); recomputing", file, type(exc).__name__, exc)
        return None

