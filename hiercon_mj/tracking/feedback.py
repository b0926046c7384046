r"""Feedback linearization + backstepping tracker for the dynamic unicycle (thesis appendix C, corrected).

Plant (eq. 5-6): ``ṗ = v (cos θ, sin θ)``, ``θ̇ = ω``, ``v̇ = a``, ``ω̇ = α``. With ``c = cos θ``,
``s = sin θ``, ``n = (-s, c)``, error ``e = p - x_d(t)``, ``ė = v (c, s) - ẋ_d`` and ``ξ = (e, ė)``::

    r   = ẍ_d - Kp e - Kd ė                   (desired acceleration of p)
    a   = (c, s)·r                            (feedback linearization along the heading)
    ω_d = n·r / v                             (virtual control: with ω = ω_d, p̈ = r exactly)
    ξ̇   = A ξ + b (ω - ω_d),   A = [[0, I], [-Kp I, -Kd I]],   b = (0, 0, v n) = (0, 0, -v s, v c)
    α   = -σ/2 (ω - ω_d) + ω̇_d - 2 ξᵀ P b      (backstepping), AᵀP + PA = -I

so ``V = ξᵀPξ + ½ (ω - ω_d)²`` has ``V̇ = -|ξ|² - σ/2 (ω - ω_d)²``. ``ω̇_d`` is the exact time derivative
along the closed loop (the printed thesis has the wrong argument in its last factor)::

    ω̇_d = (ṅ·r + n·ṙ)/v - v̇ (n·r)/v²,   ṅ·r = -ω a,   ṙ = x_d''' - Kp ė - Kd ë,
    ë = a (c, s) + v ω n - ẍ_d            (the actual error acceleration, not the ideal -Kp e - Kd ė)

The v → 0 singularity. Wherever 1/v appears, ``v_eff = sign(v) max(|v|, v_min)`` (sign(0) = +1) replaces
v; while the floor acts, v_eff is constant, so ω̇_d uses ``v̇_eff = 0`` (the exact derivative of the
floored ω_d).

Low speed (``low_speed``). The thesis's floor, ``v_eff = sign(v) max(|v|, v_min)`` (``"floor"``), jumps
where v crosses 0 inside it: ω_d = n·r / v_eff goes from ``−n·r/v_min`` to ``+n·r/v_min``, the heading
target by 180°, and the thesis seeds a start from rest at ``v = ±v_min``, so the robot creeps off before
the reference moves and the law brakes it back through 0. With a noisy pose (n·r = Kp × a millimetre of
estimate error ≈ 0.02 m/s²) that is a 2 rad/s command reversed in one tick; on the ``worn`` robot (2 mm
mocap noise, 50 ms delay) the tracker spun the robot to 130° and back at up to 28 rad/s in the first
second and broke P1 by 10–15 mm (docs: sim-to-real.md, "The start transient, found and fixed").
``"smooth"`` (the default)
replaces 1/v by the odd, C¹ inverse ``g(v) = v³ / (v⁴ + v_min⁴)``: ``g = 1/v (1 − O((v_min/v)⁴))`` above
the floor (0.94/v at 2 v_min, 0.996/v at 4 v_min), ``g(0) = 0`` and ``g'(0) = 0``: at rest a lateral
error (which a unicycle cannot correct without moving) turns nothing, and a reversal crosses v = 0
continuously (ω_d → 0 and back, no jump). ω̇_d is exact for it: ``ω̇_d = (d/dt n·r) g(v) + n·r g'(v) v̇``,
``g'(v) = v² (3 v_min⁴ − v⁴) / (v⁴ + v_min⁴)²``. A start from rest is seeded at ``v = 0`` (not ±v_min:
nothing is singular there); its direction (the seed's sign, which the heading gate passes as ±v_min) is
:attr:`~FeedbackLinearizationTracker.direction` until v has a sign.

The step reports the floor (:attr:`UnicycleCommand.singular`, :attr:`singular_steps`). Inside the
floor ``V̇ = -|ξ|² - σ/2 (ω - ω_d)²`` no longer holds exactly (p̈ differs from r by ``(v/v_eff - 1) n (n·r)``).

Dynamic extension. The robots take velocity commands, so the tracker integrates (a, α) itself: its state
``(v_c, ω_c)`` plays the role of the plant's (v, ω) (``velocity_source = 'internal'``; the measured
state.v/omega only seed it at :meth:`~FeedbackLinearizationTracker.reset`). Each step advances
``(v_c, ω_c)`` by the previous (a, α) over the elapsed time, evaluates the law, and commands the mean over
the coming period, ``v_c + a h/2``, ``ω_c + α h/2`` (h = config period): under a held (a, α), the exact
mean of the dynamic unicycle's v and ω. The integrators are clamped to what the wheels can do
(``|v_c| ≤ wheel_speed_max``, ``|ω_c| ≤ 2 wheel_speed_max / L``) so saturation does not wind them up.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hiercon_mj.tracking.config import TrackingConfig
from hiercon_mj.tracking.interpolator import Reference
from hiercon_mj.tracking.unicycle import UnicycleCommand, UnicycleState


def lyapunov_matrix(kp: float, kd: float) -> np.ndarray:
    """``P (4, 4)`` with ``AᵀP + PA = -I`` for ``A = [[0, I], [-kp I, -kd I]]`` (SciPy's Bartels–Stewart
    ``solve_continuous_lyapunov``, the solver python-control's ``lyap`` wraps without slycot).

    ``solve_continuous_lyapunov(a, q)`` solves ``a X + X aᴴ = q``; ``a = Aᵀ``, ``q = −I`` gives the equation
    above. SciPy, not python-control, at run time: importing python-control pulls in matplotlib.pyplot
    (~1.3 s), and a Ctrl-C landing inside that import left it half-initialised for the run's summary
    (``tests/test_e2e_sigint.py``); the tests check P against the closed form and against python-control.

    Raises:
        ValueError: non-positive gains (A would not be Hurwitz and P not positive definite).
    """
    if not (kp > 0 and kd > 0):
        raise ValueError(f"`kp` and `kd` must be positive, got kp={kp!r}, kd={kd!r}")
    from scipy.linalg import solve_continuous_lyapunov

    eye = np.eye(2)
    A = np.block([[np.zeros((2, 2)), eye], [-kp * eye, -kd * eye]])
    P = np.asarray(solve_continuous_lyapunov(A.T, -np.eye(4)), dtype=float)
    return 0.5 * (P + P.T)


@dataclasses.dataclass(frozen=True)
class LawOutput:
    """One evaluation of the law: inputs, virtual control and the Lyapunov function's pieces.

    Attributes:
        a: forward acceleration [m/s²].  alpha: angular acceleration [rad/s²].
        omega_d: virtual turn rate [rad/s].  omega_d_dot: its time derivative [rad/s²].
        xi: ``(4,)`` = (e_x, e_y, ė_x, ė_y) [m, m, m/s, m/s].
        lyapunov: ``V = ξᵀPξ + ½(ω - ω_d)²``.
        lyapunov_rate: ``-|ξ|² - σ/2 (ω - ω_d)²`` (V̇ when the singularity guard is off).
        singular: the ``v_min`` floor acted.
    """

    a: float
    alpha: float
    omega_d: float
    omega_d_dot: float
    xi: tuple[float, float, float, float]
    lyapunov: float
    lyapunov_rate: float
    singular: bool


class FeedbackLinearizationTracker:
    """Appendix C's law (corrected) with its dynamic extension; see the module docstring.

    Args:
        config: gains ``kp``, ``kd``, ``sigma``, the floor ``v_min``, ``period`` and ``velocity_source``.

    Attributes:
        P: the Lyapunov matrix ``(4, 4)``.
        steps: number of :meth:`step` calls since :meth:`reset`.
        singular_steps: how many of them had the ``v_min`` floor acting.
        last: the :class:`LawOutput` of the latest step (``None`` before the first).
    """

    def __init__(self, config: TrackingConfig | None = None) -> None:
        cfg = config or TrackingConfig()
        self.config = cfg
        self.P = lyapunov_matrix(cfg.kp, cfg.kd)
        P = self.P.tolist()
        self._P = P
        self._kp, self._kd, self._sigma, self._vmin = cfg.kp, cfg.kd, cfg.sigma, cfg.v_min
        self._h = cfg.period
        self._measured = cfg.velocity_source == "measured"
        self._v_cap = cfg.wheel_speed_max
        self._w_cap = 2.0 * cfg.wheel_speed_max / cfg.wheel_base
        self._v = cfg.v_min
        self._w = 0.0
        self._smooth = cfg.low_speed == "smooth"
        self._vmin4 = cfg.v_min**4
        self._dir = 1.0  # the direction of the latest start from rest (``direction`` while v = 0)
        self._a = 0.0
        self._alpha = 0.0
        self._t_prev: float | None = None
        self._last_raw: tuple | None = None
        self.steps = 0
        self.singular_steps = 0

    def reset(self, state: UnicycleState) -> None:
        """Seed the integrators from ``state``. ``|v| <= v_min`` is a start from rest in the direction of
        sign(v) (sign(0) = +1): ``v = 0`` (``low_speed = "smooth"``) or the thesis's ±v_min (``"floor"``)."""
        v = state.v
        if abs(v) <= self._vmin:
            self._dir = -1.0 if v < 0 else 1.0
            v = 0.0 if self._smooth else self._dir * self._vmin
        self._v, self._w = float(v), float(state.omega)
        self._a = self._alpha = 0.0
        self._t_prev = None
        self._last_raw = None
        self.steps = self.singular_steps = 0

    def law(self, x: float, y: float, theta: float, v: float, omega: float, ref: Reference) -> tuple:
        """The law at one instant: ``(a, α, ω_d, ω̇_d, ξ, singular)`` (plain floats, no state change)."""
        kp, kd = self._kp, self._kd
        c = math.cos(theta)
        s = math.sin(theta)
        px, py = ref.p
        dpx, dpy = ref.dp
        ddpx, ddpy = ref.ddp
        dddpx, dddpy = ref.dddp
        ex = x - px
        ey = y - py
        edx = v * c - dpx
        edy = v * s - dpy
        rx = ddpx - kp * ex - kd * edx
        ry = ddpy - kp * ey - kd * edy
        a = c * rx + s * ry
        nr = c * ry - s * rx
        singular = abs(v) < self._vmin
        if self._smooth:
            v2 = v * v
            den = v2 * v2 + self._vmin4
            g = v * v2 / den  # the C¹ inverse of v (module docstring)
            gp = v2 * (3.0 * self._vmin4 - v2 * v2) / (den * den)
        else:
            ve = (-self._vmin if v < 0 else self._vmin) if singular else v
            g = 1.0 / ve
            gp = 0.0 if singular else -g * g  # inside the floor v_eff is constant
        wd = nr * g
        vw = v * omega
        eddx = a * c - vw * s - ddpx
        eddy = a * s + vw * c - ddpy
        rdx = dddpx - kp * edx - kd * eddx
        rdy = dddpy - kp * edy - kd * eddy
        nr_dot = c * rdy - s * rdx - omega * a
        wd_dot = nr_dot * g + nr * gp * a
        bx = -v * s
        by = v * c
        P = self._P
        P0, P1, P2, P3 = P
        xiPb = (ex * (P0[2] * bx + P0[3] * by) + ey * (P1[2] * bx + P1[3] * by)
                + edx * (P2[2] * bx + P2[3] * by) + edy * (P3[2] * bx + P3[3] * by))
        alpha = -0.5 * self._sigma * (omega - wd) + wd_dot - 2.0 * xiPb
        return a, alpha, wd, wd_dot, (ex, ey, edx, edy), singular

    def evaluate(self, state: UnicycleState, ref: Reference) -> LawOutput:
        """The law at ``state`` (its own v, ω) with V and V̇'s closed form; no tracker state changes."""
        a, alpha, wd, wd_dot, xi, singular = self.law(state.x, state.y, state.theta, state.v, state.omega, ref)
        return self._output(a, alpha, wd, wd_dot, xi, singular, state.omega)

    def _output(self, a: float, alpha: float, wd: float, wd_dot: float, xi: tuple[float, ...], singular: bool,
                omega: float) -> LawOutput:
        P = self.P
        xv = np.asarray(xi)
        dw = omega - wd
        V = float(xv @ P @ xv) + 0.5 * dw * dw
        Vdot = -float(xv @ xv) - 0.5 * self._sigma * dw * dw
        return LawOutput(a, alpha, wd, wd_dot, tuple(xi), V, Vdot, singular)

    def step(self, state: UnicycleState, reference: Reference, t: float) -> UnicycleCommand:
        """One tracker period at time ``t`` [s]: the (v, ω) command to hold until the next step.

        Raises:
            ValueError: ``t`` earlier than the previous step's time.
        """
        if self._t_prev is not None and t < self._t_prev:
            raise ValueError(f"`t` = {t!r} s is earlier than the previous step at {self._t_prev!r} s")
        if self._measured:
            v, w = state.v, state.omega
        else:
            if self._t_prev is not None:
                dt = t - self._t_prev
                v = self._v + self._a * dt
                w = self._w + self._alpha * dt
                cap, wcap = self._v_cap, self._w_cap
                v = cap if v > cap else (-cap if v < -cap else v)
                w = wcap if w > wcap else (-wcap if w < -wcap else w)
                self._v, self._w = v, w
            v, w = self._v, self._w
        raw = self.law(state.x, state.y, state.theta, v, w, reference)
        a, alpha = raw[0], raw[1]
        singular = raw[5]
        self._a, self._alpha = a, alpha
        self._t_prev = t
        self._last_raw = (*raw, w)
        self.steps += 1
        if singular:
            self.singular_steps += 1
        h2 = 0.5 * self._h
        return UnicycleCommand(v + a * h2, w + alpha * h2, a, alpha, singular)

    @property
    def last(self) -> LawOutput | None:
        """The law's output at the latest step (with V and V̇ there), or ``None`` before the first step."""
        if self._last_raw is None:
            return None
        a, alpha, wd, wd_dot, xi, singular, w = self._last_raw
        return self._output(a, alpha, wd, wd_dot, xi, singular, w)

    @property
    def direction(self) -> int:
        """+1 when the tracker drives forwards, -1 backwards: the sign of v_c, or at a start from rest
        (v_c = 0) the seed's direction."""
        if self._v == 0.0:
            return -1 if self._dir < 0 else 1
        return -1 if self._v < 0 else 1

    @property
    def velocity(self) -> tuple[float, float]:
        """The dynamic extension's ``(v_c [m/s], ω_c [rad/s])`` at the latest step."""
        return self._v, self._w
