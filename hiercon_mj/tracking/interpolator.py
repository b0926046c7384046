r"""The interpolator T_α,T (thesis appendix B, rebuilt): mid-level points → a C³ reference.

The middle layer is the double integrator ``p[k+1] = p[k] + T v[k]``, ``v[k+1] = v[k] + u[k]``. Its
*linear interpolator* x̄ (thesis def. 4-1.2) joins the points ``p_k`` at ``t_k = t0 + kT`` by straight
segments; the slope of segment k is ``s_k = (p_{k+1} - p_k)/T``, which is exactly the mid-level velocity
``v_k`` when the points come from the model. x̄ has a corner at every knot, where its velocity jumps by
``Δv_k = s_k - s_{k-1}`` (= ``u[k-1]`` for model points, so ``|Δv_k| ≤ dv_max`` componentwise).

Construction (appendix B as printed is garbled; see the shared seed notes). The reference is x̄ plus,
at each knot, a corner-rounding term supported on the window ``|t - t_k| < w``, ``w = αT/2`` (so windows
of neighbouring knots never overlap for ``0 < α ≤ 1``)::

    x(t) = x̄(t) + d_k(t - t_k),     d_k(τ) = -(w/2) Δv_k h(|τ|/w)   for |τ| < w,  0 elsewhere
    h(u) = u (1 - u)⁴ (3u + 2) / 2 = u - 5/2 u² + 5 u⁴ - 5 u⁵ + 3/2 u⁶

h is the unique degree-6 polynomial with ``h(0) = 0`` (x passes through ``p_k`` at ``t_k``),
``h'(0) = 1`` (d's kink ``-Δv_k`` cancels x̄'s velocity jump, so ẋ is continuous with
``ẋ(t_k) = (s_{k-1} + s_k)/2``), ``h'''(0) = 0`` (d is even, so d'' is continuous at 0 automatically and
d''' is continuous iff h'''(0) = 0), and ``h = h' = h'' = h''' = 0`` at u = 1 (d joins the straight
segments C³). So x is C³ everywhere: the tracker's ẍ_d and x_d''' (appendix C) have no jumps; the fourth
derivative jumps at the window edges.

Deviation bound (what B_δ must absorb). In knot k's window ``|x(t) - x̄(t)| = (αT/4) |Δv_k| h(|τ|/w)``
(the same vector factor in every component, so the bound holds componentwise and in any norm), and 0
outside the windows. ``h ≥ 0`` on [0, 1]; ``h'(u) = (1 - u)³ (1 - 2u - 9u²)`` vanishes inside (0, 1)
only at ``u* = (√10 - 1)/9 ≈ 0.24025``, hence

    |x(t) - x̄(t)| ≤ c α T |Δv|,   c = h(u*)/4 = 5300√10/177147 - 23875/354294 ≈ 0.0272236

and the bound is attained at ``|t - t_k| = u* w``. For comparison, a cubic smoothstep velocity blend over
the same window deviates by 3/32 ≈ 0.094 (thesis eq. B-2) at the window centre, but that curve does not
pass through the points; this one does, at the price of larger peaks in the higher derivatives (below).

Peak derivatives of the rounding term (useful for actuator budgets), per knot, with ``|Δv| = |Δv_k|``:
``|ẋ - ẋ̄| ≤ |Δv|/2`` (the velocity overshoots the range [s_{k-1}, s_k] by at most 0.1437 |Δv|),
``|ẍ| ≤ 5 |Δv|/(αT)`` (at the knot), ``|x'''| ≤ 28.17 |Δv|/(αT)²`` (``2 max|h'''| = 28.168`` at
``u = (10 - √28)/18``); both are attained (:data:`ACCEL_CONSTANT`, :data:`JERK_CONSTANT`).

Streaming. :class:`StreamingInterpolator` receives a new prediction every T (``push``). Because the
mid-level state at t0 already fixes the slope of the first segment after t0 (``v[0]``), a prediction
consistent with the previous one (its state at t0 equal to the previous prediction there) leaves the
reference unchanged on every instant already evaluated: the window around t0 only needs ``s_{-1}`` and
``s_0``. To stay C³ also when a prediction is *not* consistent (replanning, a mid-level state reset), the
new curve is handed over with a C³ blend ``x = x_old + S((t - t_h)/τ_h) (x_new - x_old)`` over
``[t_h, t_h + τ_h]``, ``S(u) = 35u⁴ - 84u⁵ + 70u⁶ - 20u⁷`` (S', S'', S''' vanish at both ends), where
``t_h = max(t0, latest evaluated t)``. For a consistent prediction x_old = x_new there and the blend is
a no-op (up to rounding); for an inconsistent one the deviation from the new linear interpolator during
the handover is at most ``max(|x_old - x̄_new|, c α T |Δv|)`` (a convex combination).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence

import numpy as np

#: ``u* = (√10 - 1)/9``: where the rounding term h peaks (fraction of the half-window ``w = αT/2``).
PEAK_FRACTION: float = (math.sqrt(10.0) - 1.0) / 9.0
#: ``c`` in ``|x - x̄| ≤ c α T |Δv|`` (derived in the module docstring): ``h(u*)/4 ≈ 0.0272236``.
DEVIATION_CONSTANT: float = 5300.0 * math.sqrt(10.0) / 177147.0 - 23875.0 / 354294.0
#: ``|ẍ| ≤ ACCEL_CONSTANT |Δv| / (αT)``, attained at the knot (``|h''(0)| = 5``).
ACCEL_CONSTANT: float = 5.0
_U_JERK = (10.0 - math.sqrt(28.0)) / 18.0  # where h''' peaks: root of h'''' = 60 (9u² - 10u + 2)
#: ``|x'''| ≤ JERK_CONSTANT |Δv| / (αT)²``, ``JERK_CONSTANT = 2 max h''' ≈ 28.168`` (attained).
JERK_CONSTANT: float = 2.0 * (180.0 * _U_JERK**3 - 300.0 * _U_JERK**2 + 120.0 * _U_JERK)
#: The thesis's constant (eq. B-2), a cubic smoothstep velocity blend at its window centre.
THESIS_DEVIATION_CONSTANT: float = 3.0 / 32.0


def deviation_bound(alpha: float, period: float, dv: float) -> float:
    """``c α T |Δv|`` [m]: the largest distance between the reference and the linear interpolator.

    Args:
        alpha: blend window as a fraction of the period (0 < alpha <= 1).
        period: middle-layer period T [s].
        dv: largest velocity jump ``|v_{k+1} - v_k|`` at a knot [m/s] (per component for an L∞ bound).
    """
    _check_alpha_period(alpha, period)
    return DEVIATION_CONSTANT * alpha * period * abs(dv)


def _check_alpha_period(alpha: float, period: float) -> None:
    if not (isinstance(period, numbers.Real) and math.isfinite(period) and period > 0.0):
        raise ValueError(f"`period` must be a positive number of seconds, got {period!r}")
    if not (isinstance(alpha, numbers.Real) and math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ValueError(f"`alpha` must be in (0, 1], got {alpha!r}")


@dataclasses.dataclass(frozen=True, slots=True)
class Reference:
    """The reference at time ``t`` [s]: position [m] and its first three time derivatives.

    ``p``, ``dp``, ``ddp``, ``dddp`` are ``(2,)`` tuples of floats (x, y) in m, m/s, m/s², m/s³
    (tuples keep the tracker's hot path free of small numpy arrays; ``np.asarray(ref.p)`` gives an array).
    """

    t: float
    p: tuple[float, float]
    dp: tuple[float, float] = (0.0, 0.0)
    ddp: tuple[float, float] = (0.0, 0.0)
    dddp: tuple[float, float] = (0.0, 0.0)


def _rounding(u: float) -> tuple[float, float, float, float]:
    """``h, h', h'', h'''`` at ``u`` in [0, 1]."""
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    h = u - 2.5 * u2 + 5.0 * u4 - 5.0 * u4 * u + 1.5 * u4 * u2
    h1 = 1.0 - 5.0 * u + 20.0 * u3 - 25.0 * u4 + 9.0 * u4 * u
    h2 = -5.0 + 60.0 * u2 - 100.0 * u3 + 45.0 * u4
    h3 = 120.0 * u - 300.0 * u2 + 180.0 * u3
    return h, h1, h2, h3


class _Curve:
    """One prediction's reference: knots ``t_base + jT``, points ``P[j]``, slopes ``S[j]`` (S[j] before
    knot j, S[j+1] after it; S[0] = incoming slope, S[K] = outgoing slope after the last knot)."""

    __slots__ = ("K", "period", "px", "py", "sx", "sy", "t_base", "w")

    def __init__(
        self, t_base: float, period: float, w: float, px: list[float], py: list[float], sx: list[float],
        sy: list[float],
    ) -> None:
        self.t_base, self.period, self.w = t_base, period, w
        self.px, self.py, self.sx, self.sy = px, py, sx, sy
        self.K = len(px)

    def linear(self, t: float) -> tuple[float, float]:
        """The linear interpolator x̄(t) [m]."""
        j, tau = self._knot(t)
        side = j + 1 if tau >= 0.0 else j
        return self.px[j] + self.sx[side] * tau, self.py[j] + self.sy[side] * tau

    def _knot(self, t: float) -> tuple[int, float]:
        j = round((t - self.t_base) / self.period)
        if j < 0:
            j = 0
        elif j >= self.K:
            j = self.K - 1
        return j, t - (self.t_base + j * self.period)

    def eval(self, t: float) -> tuple[float, float, float, float, float, float, float, float]:
        """``(x, y, ẋ, ẏ, ẍ, ÿ, x''', y''')`` at ``t`` [s]."""
        j, tau = self._knot(t)
        side = j + 1 if tau >= 0.0 else j
        sx, sy = self.sx[side], self.sy[side]
        x = self.px[j] + sx * tau
        y = self.py[j] + sy * tau
        w = self.w
        atau = abs(tau)
        if atau >= w:
            return x, y, sx, sy, 0.0, 0.0, 0.0, 0.0
        dvx = self.sx[j + 1] - self.sx[j]
        dvy = self.sy[j + 1] - self.sy[j]
        h, h1, h2, h3 = _rounding(atau / w)
        sgn = 1.0 if tau >= 0.0 else -1.0
        # d(τ) = -(w/2) Δv h(|τ|/w): d' = -(Δv/2) sgn h', d'' = -(Δv/(2w)) h'', d''' = -(Δv/(2w²)) sgn h'''
        f0 = -0.5 * w * h
        f1 = -0.5 * sgn * h1
        f2 = -0.5 * h2 / w
        f3 = -0.5 * sgn * h3 / (w * w)
        return (x + f0 * dvx, y + f0 * dvy, sx + f1 * dvx, sy + f1 * dvy, f2 * dvx, f2 * dvy, f3 * dvx, f3 * dvy)


def _septic(u: float) -> tuple[float, float, float, float]:
    """``S, S', S'', S'''`` of the C³ smoothstep ``35u⁴ - 84u⁵ + 70u⁶ - 20u⁷`` at u in [0, 1]."""
    u2 = u * u
    u3 = u2 * u
    om = 1.0 - u
    s = u3 * u * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u3)
    s1 = 140.0 * u3 * om * om * om
    s2 = 420.0 * u2 * om * om * (1.0 - 2.0 * u)
    s3 = 840.0 * u * om * (1.0 - 5.0 * u + 5.0 * u2)
    return s, s1, s2, s3


class _Handover:
    """``old`` until ``t_h``, ``new`` after ``t_h + tau``, a C³ blend between."""

    __slots__ = ("new", "old", "t_h", "tau")

    def __init__(self, old: _Curve | _Handover, new: _Curve, t_h: float, tau: float) -> None:
        self.old, self.new, self.t_h, self.tau = old, new, t_h, tau

    def eval(self, t: float) -> tuple[float, float, float, float, float, float, float, float]:
        """``(x, y, ẋ, ẏ, ẍ, ÿ, x''', y''')`` at ``t`` [s]: the old curve, the blend, or the new one."""
        if t <= self.t_h:
            return self.old.eval(t)
        if t >= self.t_h + self.tau:
            return self.new.eval(t)
        o = self.old.eval(t)
        n = self.new.eval(t)
        s, s1, s2, s3 = _septic((t - self.t_h) / self.tau)
        it = 1.0 / self.tau
        s1 *= it
        s2 *= it * it
        s3 *= it * it * it
        out = []
        for c in (0, 1):  # Leibniz rule on x_old + S (x_new - x_old), per component
            d0, d1, d2, d3 = (n[c] - o[c], n[2 + c] - o[2 + c], n[4 + c] - o[4 + c], n[6 + c] - o[6 + c])
            out.append((
                o[c] + s * d0,
                o[2 + c] + s1 * d0 + s * d1,
                o[4 + c] + s2 * d0 + 2.0 * s1 * d1 + s * d2,
                o[6 + c] + s3 * d0 + 3.0 * s2 * d1 + 3.0 * s1 * d2 + s * d3,
            ))
        (x, dx, ddx, dddx), (y, dy, ddy, dddy) = out
        return x, y, dx, dy, ddx, ddy, dddx, dddy


def _as_points(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise ValueError(f"`{name}` must have shape (K, 2) with K >= 1, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite, got {arr.tolist()!r}")
    return arr


class StreamingInterpolator:
    """T_α,T fed by the middle layer's predictions as they arrive (see the module docstring).

    Args:
        period: middle-layer period T [s] (knot spacing of every prediction).
        alpha: blend window as a fraction of T, ``0 < alpha <= 1``.
        handover: duration τ_h [s] of the C³ handover blend after each push (default T/2).

    Raises:
        ValueError: a non-positive period or handover, alpha outside (0, 1].

    Attributes:
        velocity_mismatch: after each push, ``max |(p_{k+1} - p_k)/T - v_k|`` [m/s] over the prediction:
            0 for points of the double integrator; the reference follows the points (the slopes), and
            uses the velocities only after the last point (and before the first, on the first push).
        handover_gap: after each push, ``max |x_old - x_new|`` over the positions at ``t_h`` [m]: 0 (up
            to rounding) when the prediction is consistent with the previous one.
    """

    def __init__(self, period: float, alpha: float, *, handover: float | None = None) -> None:
        _check_alpha_period(alpha, period)
        tau = 0.5 * period if handover is None else handover
        if not (isinstance(tau, numbers.Real) and math.isfinite(tau) and tau > 0.0):
            raise ValueError(f"`handover` must be a positive number of seconds, got {handover!r}")
        self.period = float(period)
        self.alpha = float(alpha)
        self.handover = float(tau)
        self._w = 0.5 * self.alpha * self.period
        self._ref: _Curve | _Handover | None = None
        self._curve: _Curve | None = None
        self._t0: float | None = None
        self._t_eval = -math.inf
        self.velocity_mismatch = 0.0
        self.handover_gap = 0.0

    @property
    def ready(self) -> bool:
        """Whether at least one prediction was pushed."""
        return self._ref is not None

    def push(self, t0: float, points: Sequence[Sequence[float]] | np.ndarray,
             velocities: Sequence[Sequence[float]] | np.ndarray) -> None:
        """Add a prediction: ``points (K, 2)`` [m] and ``velocities (K, 2)`` [m/s] at ``t0 + kT``.

        Raises:
            ValueError: shapes other than (K, 2) (K >= 1, equal for both), non-finite values, or ``t0``
                earlier than the previous push's ``t0``.
        """
        if not (isinstance(t0, numbers.Real) and math.isfinite(t0)):
            raise ValueError(f"`t0` must be a finite time in seconds, got {t0!r}")
        pts = _as_points("points", points)
        vel = _as_points("velocities", velocities)
        if pts.shape != vel.shape:
            raise ValueError(f"`points` {pts.shape} and `velocities` {vel.shape} must have the same shape")
        if self._t0 is not None and t0 < self._t0:
            raise ValueError(f"`t0` = {t0!r} s is earlier than the previous push's t0 = {self._t0!r} s")
        T = self.period
        seg = np.diff(pts, axis=0) / T
        self.velocity_mismatch = float(np.max(np.abs(seg - vel[:-1]))) if len(seg) else 0.0
        if self._curve is None:
            s_in = vel[0]
        else:
            # slope from the previous reference's linear interpolator one period before t0 to the new
            # first point: the executed mid-level segment when pushes come every T on the same grid
            prev = self._curve.linear(t0 - T)
            s_in = (pts[0] - np.asarray(prev)) / T
        slopes = np.vstack([s_in[None, :], seg, vel[-1][None, :]])
        new = _Curve(float(t0), T, self._w, pts[:, 0].tolist(), pts[:, 1].tolist(), slopes[:, 0].tolist(),
                     slopes[:, 1].tolist())
        if self._ref is None:
            self._ref = new
            self.handover_gap = 0.0
        else:
            t_h = max(float(t0), self._t_eval)
            o = self._ref.eval(t_h)
            n = new.eval(t_h)
            self.handover_gap = max(abs(o[0] - n[0]), abs(o[1] - n[1]))
            self._ref = _Handover(self._collapse(self._ref, t_h), new, t_h, self.handover)
        self._curve = new
        self._t0 = float(t0)

    @staticmethod
    def _collapse(ref: _Curve | _Handover, t: float) -> _Curve | _Handover:
        """Drop handovers that are complete by ``t`` (their old side is never read again for times >= t)."""
        if isinstance(ref, _Handover):
            if t >= ref.t_h + ref.tau:
                return ref.new
            ref.old = StreamingInterpolator._collapse(ref.old, t)
        return ref

    def evaluate(self, t: float) -> Reference:
        """The reference at ``t`` [s] (meant for non-decreasing t; see the module docstring).

        Raises:
            RuntimeError: nothing was pushed yet.
            ValueError: ``t`` is not finite.
        """
        ref = self._ref
        if ref is None:
            raise RuntimeError("StreamingInterpolator.evaluate called before any push()")
        if not math.isfinite(t):
            raise ValueError(f"`t` must be a finite time in seconds, got {t!r}")
        if t > self._t_eval:
            self._t_eval = t
        x, y, dx, dy, ddx, ddy, dddx, dddy = ref.eval(t)
        return Reference(t, (x, y), (dx, dy), (ddx, ddy), (dddx, dddy))

    def linear(self, t: float) -> tuple[float, float]:
        """The newest prediction's linear interpolator x̄(t) [m] (the contract's reference for B_δ).

        Raises:
            RuntimeError: nothing was pushed yet.
        """
        if self._curve is None:
            raise RuntimeError("StreamingInterpolator.linear called before any push()")
        return self._curve.linear(t)


def interpolate(period: float, alpha: float, t0: float, points: np.ndarray, velocities: np.ndarray,
                times: np.ndarray) -> np.ndarray:
    """Batch form: the reference of one prediction at ``times (M,)`` → ``(M, 4, 2)`` [p, ṗ, p̈, p⃛]."""
    interp = StreamingInterpolator(period, alpha)
    interp.push(t0, points, velocities)
    out = np.empty((len(times), 4, 2))
    for i, t in enumerate(np.asarray(times, dtype=float)):
        r = interp.evaluate(float(t))
        out[i] = (r.p, r.dp, r.ddp, r.dddp)
    return out
