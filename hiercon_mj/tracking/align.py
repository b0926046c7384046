r"""Heading gate: turn in place before a move that starts from rest, or drive it in reverse (thesis mode).

Why. The feedback-linearization tracker follows a *point*; a unicycle at rest can only move that point
along its heading. When the reference starts to move at an angle φ to the heading, the tracker first has to
turn the robot (``ω_d = n·r / v`` with v at its floor) while the reference already runs away, and the
plant leaves the P1 tube in that start transient: 135° from the first move costs thesis_ch7 its P1 on
MuJoCo, and the team scenario's robots, which start again from rest after every hold, turn up to 180°.

What. At a period boundary where the mid-level state x_m is at rest and the middle layer's new prediction
moves x_m, the gate compares the direction ψ of the predicted motion (from x[0] to the first predicted
position more than ``min_travel`` away) with the estimated heading θ̂:

* forward error ``φ_f = wrap(ψ - θ̂)`` and, with ``reverse`` on, reverse error ``φ_r = wrap(ψ + π - θ̂)``;
  the smaller one decides the direction (driving backwards: the tracker's dynamic extension restarts at
  ``v = -v_min``; the law is symmetric under (θ, v) → (θ + π, -v));
* ``|φ| ≤ threshold``: the move starts now, with the tracker restarted for that direction;
* ``|φ| > threshold``: the middle layer *holds* x_m at rest for this period (the prediction is not applied;
  x_m(t + T) = x_m(t), a valid double-integrator step with u = -v), and the bottom layer turns the robot in
  place, ``v = 0, ω = sat(k_ω wrap(θ* - θ̂), ω_max)`` towards ``θ* = ψ`` (or ``ψ + π``). The held period
  counts against P2's N: the MPC's terminal window shrinks by one (it must still reach C_pj in N periods
  from the command), so the gate never hides a slow transition from P2.

The plant's position does not move while it turns (ideal plant; a few 0.1 mm on MuJoCo), so P1's tube
around the resting x_m holds through the turn.

The restart (:class:`hiercon_mj.runtime.stack.RobotStack`, ``tracking.align_start``). After a held period
x_m is at rest, so the next prediction's first step is flat (``p[1] = p[0] + T v[0]``) and the move only
begins at the next boundary t_k. The gate keeps turning through that period and hands over to the tracker
at ``t_k - u* αT/2``, where the interpolator's rounding before t_k is at rest (``h'(u*) = 0``). Why: the
held step brakes x_m by ``T v`` (up to ``T · REST_SPEED`` = 4 mm) while the robot turns in place, so the
plant ends up beside the path it now faces; the feedback law run through the flat period at its
``v_min`` floor answers 2 mm of that with ``ω_d = Kp e / v_min ≈ 3.4 rad/s`` and turned the team robots
2–3 rad off the new heading before the move began (P1: 9.3–9.8 mm of δ = 10 mm). Handed over at the
reference's rest point, the same 2 mm are corrected while the robot drives along the heading.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hiercon_mj.tracking.unicycle import UnicycleCommand

_TWO_PI = 2.0 * math.pi


def wrap(a: float) -> float:
    """Angle [rad] wrapped into (-π, π]."""
    return math.pi - (math.pi - a) % _TWO_PI


@dataclasses.dataclass(frozen=True)
class GateDecision:
    """What the gate decided for one prediction.

    Attributes:
        align: hold x_m and turn in place this period.
        heading: the heading θ* [rad] to turn to (the motion direction, or its opposite when reversing).
        reverse: the move is driven backwards.
        error: the heading error |θ* - θ̂| [rad] at the decision.
    """

    align: bool
    heading: float
    reverse: bool
    error: float


class HeadingGate:
    """The rotate-in-place / reverse gate (see the module docstring).

    Args:
        threshold: turn in place above this heading error [rad] (0 < threshold <= π).
        k_omega: turn gain [1/s].  omega_max: turn-rate cap [rad/s].
        reverse: allow driving a move backwards when that needs less turning.
        min_travel: the predicted motion's direction is taken at the first point this far from x[0] [m].
    """

    def __init__(self, threshold: float, *, k_omega: float, omega_max: float, reverse: bool = True,
                 min_travel: float = 1e-3) -> None:
        if not (0.0 < threshold <= math.pi):
            raise ValueError(f"`threshold` must be in (0, pi] rad, got {threshold!r}")
        if not (k_omega > 0 and omega_max > 0 and min_travel > 0):
            raise ValueError(f"`k_omega`, `omega_max` and `min_travel` must be positive, got "
                             f"{k_omega!r}, {omega_max!r}, {min_travel!r}")
        self.threshold = float(threshold)
        self.k_omega = float(k_omega)
        self.omega_max = float(omega_max)
        self.reverse = bool(reverse)
        self.min_travel = float(min_travel)
        self.target: float | None = None
        self.turns = 0

    def direction(self, points: np.ndarray) -> float | None:
        """ψ [rad] of the predicted motion ``points (K, 2)``, or ``None`` when it stays within min_travel."""
        d = np.asarray(points, dtype=float)[:, :2] - np.asarray(points, dtype=float)[0, :2]
        far = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) > self.min_travel)
        if not len(far):
            return None
        k = int(far[0])
        return math.atan2(float(d[k, 1]), float(d[k, 0]))

    def decide(self, heading: float, psi: float) -> GateDecision:
        """Forward or reverse, and whether to turn first, for motion direction ``psi`` at ``heading``."""
        ef = wrap(psi - heading)
        er = wrap(psi + math.pi - heading)
        rev = self.reverse and abs(er) < abs(ef)
        err = abs(er) if rev else abs(ef)
        target = wrap(psi + math.pi) if rev else wrap(psi)
        return GateDecision(err > self.threshold, target, rev, err)

    def turn(self, theta: float) -> UnicycleCommand:
        """(v = 0, ω) towards :attr:`target` from heading ``theta`` [rad]; zero once there."""
        if self.target is None:
            return UnicycleCommand(0.0, 0.0)
        w = self.k_omega * wrap(self.target - theta)
        cap = self.omega_max
        w = cap if w > cap else (-cap if w < -cap else w)
        return UnicycleCommand(0.0, w)
