"""The parameters the middle layer's sets depend on: :class:`SetParams` (T, N, v_max, dv_max, δ).

The sets are computed for the double integrator of the transition MPC, so these five numbers are a subset
of the MPC's config; the sets take them as their own type and import nothing from :mod:`hiercon_mj.mpc`.
Any object with these five attributes (``hiercon_mj.mpc.MpcConfig`` is one) converts with
:meth:`SetParams.of`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

__all__ = ["SetParams", "SetParamsLike"]


class SetParamsLike(Protocol):
    """Anything carrying the five set parameters as attributes (e.g. ``MpcConfig``)."""

    period: float
    horizon: int
    v_max: float
    dv_max: float
    delta: float


@dataclasses.dataclass(frozen=True)
class SetParams:
    """Parameters of the invariant sets and reachability checks.

    Attributes:
        period: middle-layer period T [s].
        horizon: horizon N [steps] of the reachability check ``C_pi ⊆ R_N(C_pj)``.
        v_max: ``|vx| + |vy| <= v_max`` [m/s].
        dv_max: ``|u_i| <= dv_max`` [m/s per step].
        delta: half-width of the L∞ tracking ball B_δ [m] (cells are eroded by it).
    """

    period: float
    horizon: int
    v_max: float
    dv_max: float
    delta: float

    def __post_init__(self) -> None:
        for name in ("period", "v_max", "dv_max", "delta"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"set parameter `{name}` must be a positive number, got {v!r}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"set parameter `horizon` must be an integer >= 1, got {self.horizon!r}")

    @classmethod
    def of(cls, source: SetParams | SetParamsLike) -> SetParams:
        """``source`` itself, or the five attributes of a config that has them (``MpcConfig``).

        Raises:
            TypeError: ``source`` lacks one of them (named).
        """
        if isinstance(source, SetParams):
            return source
        missing = [f.name for f in dataclasses.fields(cls) if not hasattr(source, f.name)]
        if missing:
            raise TypeError(f"set parameters need {', '.join(missing)}; {type(source).__name__} has none of those")
        return cls(**{f.name: getattr(source, f.name) for f in dataclasses.fields(cls)})
