"""Middle layer: the transition MPC (thesis appendix A) on the double integrator.

Public API: :class:`TransitionMpc` ``(workspace, sets, config).step(state (4,), (ci, cj), n) -> MpcResult``
and :class:`MpcConfig`. The sets come from :func:`hiercon_mj.sets.compute_sets`.
"""

from hiercon_mj.mpc.config import MpcConfig
from hiercon_mj.mpc.transition import MpcResult, TransitionMpc

__all__ = ["MpcConfig", "MpcResult", "TransitionMpc"]
