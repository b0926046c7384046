"""The dynamic unicycle of the thesis (eq. 5-6) and the state / command records the trackers exchange.

State ``(x, y, θ, v, ω)``: position [m], heading [rad], forward speed [m/s], turn rate [rad/s]; inputs
``(a, α)``: forward acceleration [m/s²] and angular acceleration [rad/s²]::

    ẋ = v cos θ,   ẏ = v sin θ,   θ̇ = ω,   v̇ = a,   ω̇ = α
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True, slots=True)
class UnicycleState:
    """Dynamic unicycle state: x [m], y [m], theta [rad], v [m/s], omega [rad/s]."""

    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0


@dataclasses.dataclass(frozen=True, slots=True)
class UnicycleCommand:
    """What a tracker asks of the robot for the next tracker period.

    Attributes:
        v: forward speed command [m/s] (what the wheel map consumes).
        omega: turn rate command [rad/s].
        a: forward acceleration the law computed [m/s²] (0 for controllers without a dynamic extension).
        alpha: angular acceleration the law computed [rad/s²] (idem).
        singular: ``True`` when the v → 0 singularity guard acted on this step (feedback linearization:
            ``|v| < v_min``, so ``v_min`` with v's sign replaced v in the 1/v terms).
    """

    v: float
    omega: float
    a: float = 0.0
    alpha: float = 0.0
    singular: bool = False


class DynamicUnicycle:
    """The ideal plant of eq. 5-6 with inputs held constant over each step.

    Under constant ``(a, α)``, ``v(t)`` and ``θ(t)`` are exact polynomials in t (degree 1 and 2), so
    :meth:`step` evaluates them exactly and integrates ``(ẋ, ẏ)`` with RK4's stage pattern (which for a
    right-hand side that depends on t only is Simpson's rule): local error O(dt⁵) in x, y, none in θ, v, ω.
    """

    @staticmethod
    def derivative(state: UnicycleState, a: float, alpha: float) -> tuple[float, float, float, float, float]:
        """``(ẋ, ẏ, θ̇, v̇, ω̇)`` at ``state`` under inputs ``a`` [m/s²], ``alpha`` [rad/s²]."""
        return (state.v * math.cos(state.theta), state.v * math.sin(state.theta), state.omega, a, alpha)

    @staticmethod
    def step(state: UnicycleState, a: float, alpha: float, dt: float) -> UnicycleState:
        """State after ``dt`` [s] of constant ``(a, alpha)`` (exact θ, v, ω; Simpson / RK4 for x, y).

        Raises:
            ValueError: ``dt`` is negative or not finite.
        """
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"`dt` must be a finite non-negative number of seconds, got {dt!r}")
        x, y, th, v, w = state.x, state.y, state.theta, state.v, state.omega

        def f(th_: float, v_: float) -> tuple[float, float]:
            return v_ * math.cos(th_), v_ * math.sin(th_)

        # v and ω are exactly linear in time under constant inputs; only x, y need the RK4 stages.
        h2 = 0.5 * dt
        k1x, k1y = f(th, v)
        th_m, v_m = th + h2 * w + 0.5 * alpha * h2 * h2, v + h2 * a
        k2x, k2y = f(th_m, v_m)
        k3x, k3y = k2x, k2y  # stages 2 and 3 of RK4 coincide: ẋ does not depend on x, y
        th_e, v_e = th + dt * w + 0.5 * alpha * dt * dt, v + dt * a
        k4x, k4y = f(th_e, v_e)
        return UnicycleState(
            x=x + dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            y=y + dt / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y),
            theta=th_e,
            v=v_e,
            omega=w + dt * alpha,
        )
