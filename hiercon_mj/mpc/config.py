"""Config section ``[mpc]`` of the middle layer (thesis appendix A; defaults from thesis ch. 7)."""

from __future__ import annotations

import dataclasses

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Parameters of the transition MPC and of the sets it relies on."""

    period: float = field(1.0, doc="middle-layer period T [s] (thesis: 1 s sim, 0.5 s hardware)")
    horizon: int = field(15, doc="horizon N [steps]")
    q: tuple[float, float, float, float] = field((10.0, 10.0, 1.0, 1.0), doc="diag of Q (state weight)")
    qf: tuple[float, float, float, float] = field((10.0, 10.0, 1.0, 1.0), doc="diag of Qf (terminal weight)")
    r: tuple[float, float] = field((1.0, 1.0), doc="diag of R (input weight)")
    v_max: float = field(0.5, doc="|vx| + |vy| <= v_max [m/s]")
    dv_max: float = field(0.05, doc="|u_i| <= dv_max [m/s per step] (velocity change per period)")
    delta: float = field(0.01, doc="half-width of the L-inf tracking ball B_delta [m]")
    solver: str = field("osqp", doc="CasADi conic solver plugin (not 'highs')")

    def __post_init__(self) -> None:
        if self.period <= 0:
            raise ValueError(f"`period` must be positive, got {self.period!r}")
        if self.horizon < 1:
            raise ValueError(f"`horizon` must be at least 1, got {self.horizon!r}")
        for name in ("v_max", "dv_max", "delta"):
            if getattr(self, name) <= 0:
                raise ValueError(f"`{name}` must be positive, got {getattr(self, name)!r}")
        if self.solver == "highs":
            raise ValueError("`solver` 'highs' returns wrong QP answers here; use osqp, qpoases or daqp")
