"""Config section ``[mpc]`` of the middle layer (thesis appendix A; defaults from thesis ch. 7)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from hiercon_mj.config import field

if TYPE_CHECKING:
    from hiercon_mj.sets.params import SetParams

#: Why ``dv_max`` defaults to 0.05 m/s per step (T = 1 s, N = 15, 0.25 m cells, δ = 0.01 m).
DV_MAX_REASON = (
    "Lower bound: the exact check C_pi ⊆ R_15(C_pj) for two adjacent 0.25 m cells (T = 1 s, v_max = 0.5, "
    "δ = 0.01) fails for dv_max <= 0.0085 (worst start: a vertex of C_pi moving away from p_j, which must "
    "brake, turn and cross within 15 steps) and holds from 0.009 on. Upper bound: the interpolator's "
    "deviation from the linear interpolator, c·α·T·dv_max with c ≈ 0.0272 (hiercon_mj.tracking.interpolator; "
    "the thesis's cubic blend has c = 3/32), is part of the tracking budget inside B_δ, so dv_max <= δ/(cαT) = "
    "0.37 at α = 1 (0.107 with the thesis's 3/32). 0.05 sits between, a factor 5 over the reachability "
    "threshold, with a deviation of 1.4 mm (4.7 mm with 3/32) against δ = 10 mm; larger dv_max also gives C_p "
    "fewer facets (16), hence a smaller QP. At T = 0.5 s (hardware) 0.05 passes the check too. "
    "(The thesis's '≈ 0.5 mm' would mean dv_max ≈ 0.005, for which 15 steps do not suffice.)"
)


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Parameters of the transition MPC and of the sets it relies on."""

    period: float = field(1.0, unit="s", doc="middle-layer period T [s] (thesis: 1 s sim, 0.5 s hardware)")
    horizon: int = field(15, unit="steps", doc="horizon N [steps]")
    q: tuple[float, float, float, float] = field((10.0, 10.0, 1.0, 1.0), unit="-", doc="diag of Q (state weight)")
    qf: tuple[float, float, float, float] = field((10.0, 10.0, 1.0, 1.0), unit="-", doc="diag of Qf (terminal weight)")
    r: tuple[float, float] = field((1.0, 1.0), unit="-", doc="diag of R (input weight)")
    v_max: float = field(0.5, unit="m/s", doc="|vx| + |vy| <= v_max [m/s]")
    dv_max: float = field(
        0.05, unit="m/s per step", doc="|u_i| <= dv_max [m/s per step] (velocity change per period); see DV_MAX_REASON")
    delta: float = field(0.01, unit="m", doc="half-width of the L-inf tracking ball B_delta [m]")
    solver: str = field(
        "daqp", doc="CasADi conic solver plugin: daqp (default, dual active set), qpoases, osqp; not 'highs'")
    require_start_in_invariant: bool = field(
        True, doc="at n = 0 the start state must lie in C_ci (the thesis's assumption); else a failed result")
    constraint_tol: float = field(
        1e-6, unit="m, m/s", doc="tolerance [m, m/s] for the start-state checks and the re-check of every solution")

    def __post_init__(self) -> None:
        if self.period <= 0:
            raise ValueError(f"`period` must be positive, got {self.period!r}")
        if self.horizon < 1:
            raise ValueError(f"`horizon` must be at least 1, got {self.horizon!r}")
        for name in ("v_max", "dv_max", "delta", "constraint_tol"):
            if getattr(self, name) <= 0:
                raise ValueError(f"`{name}` must be positive, got {getattr(self, name)!r}")
        if self.solver == "highs":
            raise ValueError("`solver` 'highs' returns wrong QP answers here; use osqp, qpoases or daqp")

    @property
    def set_params(self) -> SetParams:
        """The five numbers the sets depend on (T, N, v_max, dv_max, δ) as :class:`hiercon_mj.sets.SetParams`."""
        from hiercon_mj.sets.params import SetParams  # here: importing the config loads no polytope code

        return SetParams.of(self)
