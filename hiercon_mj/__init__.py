"""hiercon_mj: contract-based hierarchical control of multi-robot systems, with MuJoCo in the loop.

Layers (top to bottom): :mod:`hiercon_mj.planning` (LTL → Büchi → optimal lasso over cells),
:mod:`hiercon_mj.mpc` (transition MPC on a double integrator, sets in :mod:`hiercon_mj.sets`),
:mod:`hiercon_mj.tracking` (interpolator, feedback linearization, go-to-point fallback), all running
against one :class:`hiercon_mj.drivers.Driver` (MuJoCo, ideal, or the real Elisa-3 robots).
"""

__version__ = "0.1.0"
