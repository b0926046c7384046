"""Middle-layer sets: ``p ⊖ B_δ``, maximal control invariant sets ``C_p``, N-step reachability checks.

Public API:

* :class:`SetParams` — T, N, v_max, dv_max, δ (``SetParams.of(mpc_config)`` takes them from any config
  that has them).
* :func:`compute_sets` ``(workspace, params, *, cache_dir=None) -> WorkspaceSets`` — every cell's
  ``.eroded[cell]`` (2-D) and ``.invariant[cell]`` (4-D) polytope, ``.tube(ci, cj)``,
  ``.feasible(ci, cj)``, ``.reason(ci, cj)``, ``.removed``; cached on disk.
* :func:`transition_filter_for` ``(workspace, params, *, cache_dir=None) -> TransitionFilter`` — the
  S3 transition filter (callable ``(ci, cj) -> bool``; ``.removed = [(ci, cj, reason)]``).
"""

from hiercon_mj.sets.params import SetParams, SetParamsLike
from hiercon_mj.sets.workspace_sets import (
    TransitionFilter,
    TransitionInfo,
    WorkspaceSets,
    compute_sets,
    default_cache_dir,
    transition_filter_for,
)

__all__ = [
    "SetParams",
    "SetParamsLike",
    "TransitionFilter",
    "TransitionInfo",
    "WorkspaceSets",
    "compute_sets",
    "default_cache_dir",
    "transition_filter_for",
]
