r"""The bottom layer's start assumption ``A1.start``: the plant states from which a move keeps P1.

P1 asks ``‖p(t) − x̄(t)‖∞ ≤ δ`` with x̄ the *linear* interpolation of the mid-level samples. The tracker
follows the C³ reference x_d instead, and ``‖x_d − x̄‖∞ ≤ b = c α T dv_max``
(:func:`~hiercon_mj.tracking.interpolator.deviation_bound`, c ≈ 0.0272), so P1 holds whenever the
tracking error ``e = p − x_d`` stays within ``r = δ − b`` (8.64 mm for the defaults δ = 10 mm, α = T = 1,
dv_max = 0.05 m/s).

**Theorem** (the certificate). Let ``ξ = (e, ė)`` and ``V = ξᵀPξ + ½(ω − ω_d)²`` with ``AᵀP + PA = −I``,
``A = [[0, I], [−Kp I, −Kd I]]`` (:func:`~hiercon_mj.tracking.feedback.lyapunov_matrix`). On an interval
where the feedback linearization is exact — ``|v| ≥ v_lin`` (outside the low-speed inverse, where
``g(v) = 1/v``) and no wheel saturation (``A1.actuation``) — the corrected appendix-C law gives
``V̇ = −|ξ|² − σ/2 (ω − ω_d)² ≤ 0`` (:mod:`hiercon_mj.tracking.feedback`), so ``V(t) ≤ V(t₀)`` and, for
each axis i,

    |e_i(t)| ≤ max { |e_i| : ξᵀPξ ≤ V(t₀) } = sqrt(V(t₀) · (P⁻¹)_ii)            (level-set bound)

(the maximum of a linear function over an ellipsoid). Hence P1 holds on that interval whenever
``V(t₀) ≤ V* = r² / max_i (P⁻¹)_ii``. For Kp = 17, Kd = 4: ``(P⁻¹)_ii = 0.42354``, so from rest with
the plant at the reference (ė = 0, ω = ω_d) the bound is ``1.0014 ‖e₀‖∞`` and a plant speed v adds at
most ``0.2368 v`` (:meth:`StartCondition.describe` prints the numbers for any gains).

**The start from rest** (x_m at rest when a move is commanded). There the law is *not* exact: the
reference starts from rest, so for a moment ``|v| < v_lin`` and the low-speed inverse turns less than
ω_d asks; a plant that still rolls faster than the heading gate's rest threshold (``v_min``) is not turned
to the new direction first (the gate acts on a robot at rest only, :mod:`hiercon_mj.tracking.align`), and
the law then asks ``ω_d = n·r / v`` of several rad/s from a slow robot facing the wrong way — the mechanism
of every generated-scenario P1 failure before this assumption was enforced (plant 12.7 mm/s at the
boundary, 90° off: −27.4 mm on the ideal plant). So a move from rest additionally assumes the plant at
rest, ``|v| ≤ v_rest = v_min`` (the gate turns it in place, the reference starts at rest at the plant,
and the hand-over is rest-to-rest, :mod:`hiercon_mj.runtime.stack`). The low-speed phase after the
hand-over is not covered by the theorem; its effect is *measured* (the contract study,
``hiercon study contracts``), not proved.

So ``A1.start`` at the start of each move **from rest** (a period boundary where a command c_i → c_j,
c_i ≠ c_j, first reaches the middle layer with x_m at rest, ``‖v_m‖∞ ≤ rest_speed_mid``):

* ``bound = sqrt(V₀ · max_i (P⁻¹)_ii) ≤ r`` with ξ₀ from the estimated pose, the measured speed and the
  reference at that instant, and V₀ = ξ₀ᵀPξ₀: the law takes over at the hand-over, from rest, where
  ω_d = 0 and ω ≈ 0 (:meth:`StartCondition.margin`), and
* ``|v| ≤ v_rest`` (the plant at rest too, so the gate turns it in place before the hand-over), and
* ``‖v_m‖∞ ≤ rest_speed_mid`` where x_m is slow (up to ``slow_speed_mid``): a creeping x_m — still
  converging to the previous target when the team advances — is neither held by the gate nor fast enough
  for the law, and started a move 90° off without a turn (−13.4 mm on a generated scenario, ideal plant);
  the top layer waits while a settle hold brakes x_m to rest (:mod:`hiercon_mj.runtime.stack`).

Margin [m] = ``min(r − bound, (v_rest − |v|) · k_v, (rest_speed_mid − ‖v_m‖∞) · k_v)``, with
``k_v = sqrt(P_vv · max (P⁻¹)_ii)`` the certificate's own metres per (m/s), so every term is a length.
A move that begins while x_m moves (the MPC carries x_m on into the next transition: ``‖v_m‖∞`` above
``slow_speed_mid``) is no start for the bottom layer: the reference stays C³ through the knot and the tracker
keeps its state, so P1 there is the same obligation as inside a move, and the certificate's margin is
reported (``moving_margin``; the measured speed there is the wheels' — the command's mean over the coming
tick — which leads the reference by up to 20 mm/s while the plant accelerates, so that number is
pessimistic). What such a hand-over needs is that the law stays exact through it, and that depends on the
**turn** φ between x_m's velocity and the direction to the move's target (``A1.handover``):

* φ small (a straight continuation): the MPC keeps the velocity's direction, the reference's turn rate
  ``ω_d = (v × a) / |v|²`` stays small and |v| stays away from 0 — the theorem's premise holds;
* φ large (a corner, φ ≈ 90° on a grid, or a reversal): the velocity component along the old direction
  must be cancelled while the new one builds up, so the reference passes through a low speed while it
  accelerates sideways, and ω_d grows like |a_⊥| / |v|. On the ideal unicycle the law still follows it; on a
  plant with actuator lag τ (MuJoCo's wheel dynamics, the ``lab`` robot's latency) the heading lags by
  about τ ω_d and the position error grows with it: the mechanism of every P1 failure of the generated
  MuJoCo studies before this rule (12 of 12 scenarios, 150 generated ones on the nominal and the ``lab``
  robot: moving hand-overs into a corner, φ = 85–89°, x_m at 21–28 mm/s, the plant at 62–72 mm/s, P1 by
  0.01–12 mm over δ).

So a moving hand-over may turn at most ``max_turn`` (``run.handover_max_turn_deg``, 30°: on a grid it
separates the straight continuations, a few degrees of lateral offset, from the corners); a sharper one waits
in its cell while x_m brakes (the stay's MPC, then the settle hold's one-step brake) and then starts from
rest, where the start condition above applies. Margin [rad] = ``max_turn − φ`` per moving hand-over. It is a
stated class, measured, not a theorem: the studies (``hiercon study contracts``) are the evidence, and the
cost is lap time (corners are taken from rest).

Who provides it: the top layer (it starts moves: it does not let a robot's move start until the
assumption holds, :class:`~hiercon_mj.runtime.top.TopLayer`), so its blame goes to ``"top"``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hiercon_mj.tracking.feedback import lyapunov_matrix
from hiercon_mj.tracking.interpolator import deviation_bound


@dataclasses.dataclass(frozen=True)
class StartSample:
    """The plant and mid-level state when one move first reaches the middle layer.

    Attributes:
        t: time [s].  robot: robot name.  transition: (c_i, c_j).
        xi: ``(4,)`` (e_x, e_y, ė_x, ė_y) against the reference at t [m, m, m/s, m/s].
        omega_error: ω − ω_d [rad/s] (0 where the tracker has no ω_d).
        speed: |v| of the plant (measured) [m/s].
        mid_speed: ‖v_m‖∞ of x_m [m/s].
        turn: the angle [rad, 0 … π] between x_m's velocity and the direction from x_m to the move's target
            (the centre of C_pj the MPC steers to); 0 where x_m is at rest or there is no target.
    """

    t: float
    robot: str
    transition: tuple[str, str]
    xi: tuple[float, float, float, float]
    omega_error: float
    speed: float
    mid_speed: float
    turn: float = 0.0


@dataclasses.dataclass(frozen=True)
class StartCondition:
    """``A1.start``'s numbers for one configuration (see the module docstring).

    Attributes:
        P: ``(4, 4)`` Lyapunov matrix of the error dynamics.
        level_gain: ``max_i (P⁻¹)_ii`` over the position axes i = x, y [s⁻²·…, so that
            ``|e_i| ≤ sqrt(V · level_gain)`` in metres].
        radius: r = δ − c α T dv_max [m]: the tracking error P1 leaves the tracker.
        v_rest: plant speed below which a move may start from rest [m/s].
        rest_speed_mid: x_m counts as at rest at or below this ‖v_m‖∞ [m/s].
        slow_speed_mid: above this ‖v_m‖∞ [m/s] a move is a moving hand-over; between the two x_m creeps
            and a move may not start (:meth:`from_rest`).
        max_turn: the largest turn [rad] a moving hand-over may make (``A1.handover``); a sharper one waits
            while x_m brakes to rest and then starts from rest (π: every moving hand-over is allowed).
    """

    P: np.ndarray
    level_gain: float
    radius: float
    v_rest: float
    rest_speed_mid: float
    slow_speed_mid: float
    max_turn: float = math.pi

    @classmethod
    def derive(cls, *, kp: float, kd: float, delta: float, alpha: float, period: float, dv_max: float,
               v_rest: float, rest_speed_mid: float, slow_speed_mid: float,
               max_turn: float = math.pi) -> StartCondition:
        """The condition for gains ``kp`` [1/s²], ``kd`` [1/s], tube ``delta`` [m], interpolator ``alpha``,
        period [s], ``dv_max`` [m/s per step] and the moving hand-over's ``max_turn`` [rad].

        Raises:
            ValueError: a tube that the interpolator alone already fills (r ≤ 0), or non-positive speeds.
        """
        P = lyapunov_matrix(kp, kd)
        gain = float(np.max(np.diag(np.linalg.inv(P))[:2]))  # the position axes: |e_i| ≤ sqrt(V (P⁻¹)_ii)
        r = float(delta) - deviation_bound(alpha, period, dv_max)
        if not r > 0:
            raise ValueError(f"`delta` = {delta!r} m leaves no tracking budget: the interpolator alone may deviate "
                             f"{deviation_bound(alpha, period, dv_max):.4g} m from the linear interpolation")
        if not (v_rest > 0 and 0 < rest_speed_mid <= slow_speed_mid):
            raise ValueError(f"`v_rest` must be positive and 0 < `rest_speed_mid` <= `slow_speed_mid`, got "
                             f"{v_rest!r}, {rest_speed_mid!r}, {slow_speed_mid!r}")
        if not (isinstance(max_turn, int | float) and 0 <= max_turn <= math.pi):
            raise ValueError(f"`max_turn` must be an angle in [0, pi] rad, got {max_turn!r}")
        return cls(P, gain, r, float(v_rest), float(rest_speed_mid), float(slow_speed_mid), float(max_turn))

    @property
    def speed_gain(self) -> float:
        """Metres of tracking-error bound per m/s of velocity error: ``sqrt(P_vv · level_gain)``."""
        return math.sqrt(float(self.P[2, 2]) * self.level_gain)

    def lyapunov(self, xi: np.ndarray | tuple[float, ...], omega_error: float = 0.0) -> float:
        """``V = ξᵀPξ + ½(ω − ω_d)²`` for ``xi (4,)``."""
        x = np.asarray(xi, dtype=float)
        return float(x @ self.P @ x) + 0.5 * float(omega_error) ** 2

    def bound(self, xi: np.ndarray | tuple[float, ...], omega_error: float = 0.0) -> float:
        """The certificate's bound [m] on ``‖e(t)‖∞`` from this state (while the law is exact)."""
        return math.sqrt(self.lyapunov(xi, omega_error) * self.level_gain)

    def from_rest(self, sample: StartSample) -> bool:
        """Whether the sample is a start from (near) rest, ``‖v_m‖∞ ≤ slow_speed_mid``: the class ``A1.start``
        covers. Between ``rest_speed_mid`` and ``slow_speed_mid`` x_m creeps: the gate neither turns the robot
        first (it holds only an x_m at rest) nor is the motion fast enough for the law; such a start is refused
        (its margin is negative) until a settle hold has braked x_m to rest."""
        return sample.mid_speed <= self.slow_speed_mid

    def certificate_margin(self, sample: StartSample) -> float:
        """``r − bound`` [m]: the level-set certificate alone (any sample, moving or not)."""
        return self.radius - self.bound(sample.xi, sample.omega_error)

    def margin(self, sample: StartSample) -> float:
        """The margin [m] of a start from rest (≥ 0: the assumption holds; see the module docstring).

        The certificate is taken with V₀ = ξᵀPξ: from rest the law starts at the hand-over, after the gate
        has turned the robot in place, with ω_d = 0 (v = 0 under the smooth inverse) and ω ≈ 0, so the
        sample's ω − ω_d — the turn in progress at the period boundary, or wheel-speed noise — is not the
        hand-over's (on the ``lab`` robot its 0.03–0.1 rad/s of noise alone would move the bound by 14–46 mm
        while ξ was under 1.3 mm)."""
        return min(self.radius - self.bound(sample.xi, 0.0), (self.v_rest - sample.speed) * self.speed_gain,
                   (self.rest_speed_mid - sample.mid_speed) * self.speed_gain)

    def turn_margin(self, sample: StartSample) -> float:
        """``max_turn − turn`` [rad] of a moving hand-over (``A1.handover``, see the module docstring)."""
        return self.max_turn - float(sample.turn)

    def ready(self, sample: StartSample) -> bool:
        """Whether a move may start from this sample: a moving hand-over when it turns at most ``max_turn``
        (``A1.handover``), a start from rest when the start condition holds (``A1.start``)."""
        if not self.from_rest(sample):
            return self.turn_margin(sample) >= 0.0
        return self.margin(sample) >= 0.0

    def describe(self) -> str:
        """The numbers, for reports and docs."""
        return (f"r = {1e3 * self.radius:.2f} mm, max (P^-1)_ii = {self.level_gain:.5f}, "
                f"bound = {math.sqrt(float(self.P[0, 0]) * self.level_gain):.4f} |e0| + {self.speed_gain:.4f} |v0| "
                f"(per axis, from the level set), v_rest = {1e3 * self.v_rest:.1f} mm/s")
