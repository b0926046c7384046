"""The same control law derived symbolically with SymPy (the thesis's approach, ch. 6-3).

It is a *reference implementation*: ω̇_d comes from SymPy's own differentiation of ω_d by the chain rule
along the closed loop (not from the hand-derived formula in :mod:`hiercon_mj.tracking.feedback`), so the
tests compare the two, and ``hiercon bench tracker`` uses it as the baseline. SymPy is imported lazily
(it is a test/bench dependency, not a run-time one).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hiercon_mj.tracking.config import TrackingConfig
from hiercon_mj.tracking.feedback import lyapunov_matrix
from hiercon_mj.tracking.interpolator import Reference


class SymbolicLaw:
    """``(a, α)`` of appendix C (corrected) as SymPy expressions, lambdified.

    Args:
        config: gains and the ``v_min`` floor (numbers are substituted before lambdifying).
        modules: passed to :func:`sympy.lambdify` (default ``None`` = SymPy's default, numpy + math).

    Attributes:
        a_expr, alpha_expr: the SymPy expressions.
        args: their argument symbols, in the order the lambdified function takes them:
            ``x, y, θ, v, ω, v_eff, λ, x_d (2), ẋ_d (2), ẍ_d (2), x_d''' (2)`` where ``λ = 1`` when the
            floor is off (``v̇_eff = v̇``) and 0 when it acts (``v̇_eff = 0``); with ``low_speed = "smooth"``
            ω_d = n·r v³ / (v⁴ + v_min⁴) and v_eff, λ are unused.
    """

    def __init__(self, config: TrackingConfig | None = None, *, modules: Any = None) -> None:
        import sympy as sp

        cfg = config or TrackingConfig()
        self._vmin = cfg.v_min
        kp, kd, sigma = sp.Float(cfg.kp), sp.Float(cfg.kd), sp.Float(cfg.sigma)
        P = sp.Matrix(lyapunov_matrix(cfg.kp, cfg.kd).tolist())
        x, y, th, v, w, ve, lam = sp.symbols("x y theta v omega v_eff lambda_", real=True)
        ref = [sp.symbols(f"r{i}_x r{i}_y", real=True) for i in range(4)]
        c, s = sp.cos(th), sp.sin(th)
        e = sp.Matrix([x - ref[0][0], y - ref[0][1]])
        ed = sp.Matrix([v * c - ref[1][0], v * s - ref[1][1]])
        r = sp.Matrix([ref[2][0], ref[2][1]]) - kp * e - kd * ed
        a = c * r[0] + s * r[1]
        nr = -s * r[0] + c * r[1]
        if cfg.low_speed == "smooth":  # the C¹ inverse of v (v_eff, λ unused)
            vm4 = sp.Float(cfg.v_min) ** 4
            omega_d = nr * v**3 / (v**4 + vm4)
        else:
            omega_d = nr / ve
        # total time derivative along the closed loop: ẋ = v c, ẏ = v s, θ̇ = ω, v̇ = a, v̇_eff = λ a,
        # and each reference derivative's rate is the next one
        flow = {x: v * c, y: v * s, th: w, v: a, ve: lam * a}
        for i in range(3):
            flow[ref[i][0]] = ref[i + 1][0]
            flow[ref[i][1]] = ref[i + 1][1]
        omega_d_dot = sum(sp.diff(omega_d, q) * dq for q, dq in flow.items())
        xi = sp.Matrix([e[0], e[1], ed[0], ed[1]])
        b = sp.Matrix([0, 0, -v * s, v * c])
        alpha = -sigma / 2 * (w - omega_d) + omega_d_dot - 2 * (xi.T * P * b)[0, 0]
        self.a_expr, self.alpha_expr, self.omega_d_expr = a, alpha, omega_d
        self.args = (x, y, th, v, w, ve, lam, *[q for pair in ref for q in pair])
        kwargs = {} if modules is None else {"modules": modules}
        self._fn: Callable[..., Any] = sp.lambdify(self.args, (a, alpha), **kwargs)

    def arguments(self, x: float, y: float, theta: float, v: float, omega: float, ref: Reference) -> tuple:
        """The argument tuple for the lambdified function, with the ``v_min`` floor applied."""
        if abs(v) < self._vmin:
            ve, lam = (-self._vmin if v < 0 else self._vmin), 0.0
        else:
            ve, lam = v, 1.0
        return (x, y, theta, v, omega, ve, lam, *ref.p, *ref.dp, *ref.ddp, *ref.dddp)

    def __call__(self, x: float, y: float, theta: float, v: float, omega: float, ref: Reference) -> tuple[float, float]:
        """``(a [m/s²], α [rad/s²])`` at one instant."""
        a, alpha = self._fn(*self.arguments(x, y, theta, v, omega, ref))
        return float(a), float(alpha)

    def evalf(self, x: float, y: float, theta: float, v: float, omega: float, ref: Reference) -> tuple[float, float]:
        """The same by substitution and ``evalf`` (what a direct SymPy evaluation costs; slow)."""
        subs = dict(zip(self.args, self.arguments(x, y, theta, v, omega, ref), strict=True))
        return float(self.a_expr.evalf(subs=subs)), float(self.alpha_expr.evalf(subs=subs))
