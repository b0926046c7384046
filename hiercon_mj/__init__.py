"""hiercon_mj: contract-based hierarchical control of multi-robot systems, with MuJoCo in the loop.

Layers (top to bottom): :mod:`hiercon_mj.planning` (LTL → Büchi → optimal lasso over cells),
:mod:`hiercon_mj.mpc` (transition MPC on a double integrator, sets in :mod:`hiercon_mj.sets`),
:mod:`hiercon_mj.tracking` (interpolator, feedback linearization, go-to-point fallback), all running
against one :class:`hiercon_mj.drivers.Driver` (MuJoCo, ideal, or the real Elisa-3 robots).

The notebook API (:mod:`hiercon_mj.api`, the CLI's commands as functions) is re-exported here:
``hiercon_mj.load_experiment``, ``plan``, ``run``, ``sweep``, ``tune``, ``calibrate``, ``compare`` (imported on
first use, so ``import hiercon_mj`` stays light).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

_API = ("Run", "SweepRun", "TuneRun", "calibrate", "compare", "load_experiment", "plan", "run", "source_dir", "sweep",
        "tune")
__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    if name in _API:
        from hiercon_mj import api

        return getattr(api, name)
    raise AttributeError(f"module 'hiercon_mj' has no attribute {name!r}")
