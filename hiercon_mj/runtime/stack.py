r"""One robot's middle and bottom layers: mid-level state x_m, transition MPC, reference, tracker, wheel map.

A :class:`RobotStack` is what the thesis's block diagram draws below the top layer, for one robot::

    every T:        x_m ← model (or measured);  res = mpc.step(x_m, (c_i, c_j), n);  reference.push(res.states)
    every tracker:  ref = reference(t);  (v, ω) = tracker.step(x̂, ref, t);  wheels = wheel map(v, ω)

It holds its own state and can be driven without a driver or a top layer (tests do). The top layer tells it
*what* to do (:meth:`RobotStack.command` / :meth:`RobotStack.hold`); the loop tells it *when*
(:meth:`RobotStack.solve` at period boundaries, :meth:`RobotStack.control` at tracker ticks).

Decisions (documented where they act):

* **Mid-level state.** The MPC runs on its own double-integrator state x_m — the abstraction S_2: after each
  solve, x_m(t + T) = predicted x[1] (``run.mid_state = "model"``). ``"measured"`` starts each solve from the
  estimated position with the model's velocity (the thesis's hardware runs).
* **Heading gate** (thesis mode, ``tracking.align``): a move from rest whose direction is far off the
  heading first turns in place while x_m is held at rest, or is driven in reverse
  (:mod:`hiercon_mj.tracking.align`); a held period counts against the transition's N.
* **Heading-consistent restart** (``tracking.align_start``): when the move's first predicted step is flat
  (x_m at rest: p[1] = p[0] + T v[0], always so after a held period), the move begins at t + T; the gate keeps
  turning to the motion direction through this period and hands over to the feedback law at
  t + T - u* αT/2, where the interpolator's rounding before that knot is at rest (u* = PEAK_FRACTION), with
  the plant at rest too. Running the law through the flat period instead, at its v_min floor, turned a
  millimetre of error beside the heading (x_m's braked step moves it T v while the robot turns in place)
  into ω_d = Kp e / v_min of several rad/s and spun the robot off the heading just set.
* **Re-initialisation** (:meth:`RobotStack.reinit`): x_m ← (p, 0) with p the estimate projected into
  p ⊖ B_δ — rest is invariant, so x_m ∈ C_p — a new piece of the mid-level signal starts, and the reference
  restarts at p (it never sweeps from the old x_m to the new one).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from hiercon_mj.tracking import UnicycleCommand, UnicycleState, wheels_from_unicycle
from hiercon_mj.tracking.align import HeadingGate
from hiercon_mj.tracking.interpolator import PEAK_FRACTION, Reference
from hiercon_mj.tracking.reference import make_reference
from hiercon_mj.tracking.start import StartSample

Transition = tuple[str, str]


@dataclasses.dataclass
class Solve:
    """One middle-layer step of one robot: what was asked, from where, and the MPC's answer."""

    robot: str
    t: float
    transition: Transition
    n: int
    state: np.ndarray
    result: Any
    held: bool = False  # the heading gate held x_m at rest instead of applying the prediction
    start: Any = None  # the A1.start sample when this solve is the first of a move (tracking.start.StartSample)


@dataclasses.dataclass(frozen=True)
class _Held:
    """x_m's own step while the gate holds it: ``states (2, 4)`` = (x_m(t), x_m(t + T))."""

    states: np.ndarray


class RobotStack:
    """Middle + bottom layer of one robot (see the module docstring).

    Args:
        name: robot name.  index: its position in the team.
        mpc: the robot's transition MPC (``step(x, (ci, cj), n) -> MpcResult``).
        tracker: the bottom-layer controller (``reset(state)``, ``step(state, reference, t)``).
        tracking: the :class:`~hiercon_mj.tracking.TrackingConfig` (mode, wheel base, speed limit, α).
        period: middle-layer period T [s].  horizon: N.  lookahead: hardware-mode look-ahead (periods).
        mid: ``(4,)`` the initial mid-level state (position [m], velocity [m/s]).
        command: the first command (c_i, c_j).
        measured: ``run.mid_state == "measured"``.
        accept_hold: ``(cell, x) -> bool``: may x_m rest at ``x (4,)`` in ``cell`` (x ∈ C_cell)? The gate holds
            only where it may (default: anywhere).
        dv_max: the MPC's input bound [m/s per step]: a hold brakes x_m in one step only within it.
    """

    #: x_m counts as at rest below this speed [m/s] (|v|∞); the held step brakes it to exactly 0.
    REST_SPEED = 4e-3
    #: park when x_m's next sample moves at most this much [m] and the plant is this close to x_m (L∞) [m]
    PARK_STEP = 5e-4
    #: below this x_m speed [m/s] (|v|∞), with the plant under v_min, a move's direction is re-chosen
    SLOW_SPEED = 0.02
    PARK_RADIUS = 2.5e-3

    def __init__(self, name: str, index: int, *, mpc: Any, tracker: Any, tracking: Any, period: float,
                 horizon: int, lookahead: int, mid: np.ndarray, command: Transition,
                 measured: bool = False, accept_hold: Any = None, dv_max: float = 0.05) -> None:
        self.name = name
        self.index = index
        self.mpc = mpc
        self.tracker = tracker
        self.period = float(period)
        self.horizon = int(horizon)
        self.measured = measured
        self._wheel_base = float(tracking.wheel_base)
        self._speed_max = float(tracking.wheel_speed_max)
        self.mid = np.asarray(mid, dtype=float).copy()
        self.reference = make_reference(tracking.mode, period=period, alpha=tracking.alpha,
                                        lookahead=min(lookahead, horizon), start=self.mid[:2])
        self.gate = (HeadingGate(tracking.align_threshold, k_omega=tracking.align_k_omega,
                                 omega_max=tracking.align_omega_max, reverse=tracking.reverse,
                                 min_travel=tracking.align_min_travel)
                     if tracking.mode == "thesis" and tracking.align else None)
        self._accept_hold = accept_hold
        self._v_min = float(getattr(tracking, "v_min", 0.01))
        self.park = bool(getattr(tracking, "park", True))
        self.align_start = bool(getattr(tracking, "align_start", True))
        # the interpolator's rounding before the first knot of a move from rest is at rest at u* w before it
        self._start_lead = PEAK_FRACTION * 0.5 * float(tracking.alpha) * self.period
        self._start_at: float | None = None  # when the held-back start hands over to the tracker (align_start)
        self._start_reverse = False  # the held-back start drives backwards
        self.start_periods = 0  # periods the tracker's start waited for x_m's first move (align_start)
        self.parked = False
        self.parked_periods = 0
        self.turn_periods = 0  # periods the gate held x_m while the robot turned
        self.reversed_moves = 0  # moves from rest driven backwards
        self.command: Transition = command
        self.effective: Transition = command
        self.n = 0  # periods spent on the effective transition (the MPC's shrinking terminal window)
        self.last: Any = None  # latest successful MpcResult
        self.last_t0 = 0.0
        self.piece = 0
        # the robot as sensed (set by the loop every estimator tick)
        self.est = np.zeros(3)
        self.vw = (0.0, 0.0)
        self.cell_est: str | None = None
        self.cell_true: str | None = None
        self.stray: str | None = None  # first uncommanded cell the estimate entered since the last period
        self.cache_true: Any = None
        self.cache_est: Any = None
        # how far ahead of now the sensed state is [s]: a latency-aware driver predicts the pose to
        # now + command latency (what the next command acts on), so the tracker compares it with the
        # reference at that time, not at now (the loop sets it from the driver's ``reference_lead``)
        self.lead = 0.0
        self.rest_holds = 0  # hold periods in which x_m braked to rest (team and settle holds)
        self.hold_at_rest = bool(getattr(tracking, "hold_at_rest", True))
        self._targets: dict[str, np.ndarray] = {}  # cell -> the MPC's target position (for the hand-over turn)
        self._dv_max = float(dv_max)
        self.brakes = 0  # strays that stopped the robot until the replan
        self.settle_periods = 0  # periods the current move has waited for its start condition (A1.start)
        self.pending_start: Any = None  # the start sample of the move the next solve begins

    # -- what the top layer asks ----------------------------------------------------------------------
    def command_transition(self, command: Transition) -> None:
        """A new command from the top layer: the middle layer starts it from its current state."""
        self.command = command
        self.effective = command
        self.n = 0

    def set_effective(self, transition: Transition) -> None:
        """What the middle layer does now: the command, or a stay in c_i while the team holds it."""
        self.effective = transition
        self.n = 0

    @property
    def holding(self) -> bool:
        """Whether the middle layer is asked to stay in c_i instead of the command's move."""
        return self.effective != self.command

    def velocity(self) -> np.ndarray:
        """``(2,)`` the plant's measured velocity v (cos θ, sin θ) [m/s]."""
        th = float(self.est[2])
        return np.array([self.vw[0] * math.cos(th), self.vw[0] * math.sin(th)])

    def brake(self, t: float) -> None:
        """The robot strayed into an uncommanded cell: stop chasing the stale reference until the top layer
        replans at the next period boundary — the reference restarts at rest at the estimate, so the
        tracker brings the plant to rest where it is (a pushed robot no longer races back across cells)."""
        if self.gate is not None:
            self.gate.target = None
        self._start_at = None
        self.parked = False
        self.reference.restart(t, np.asarray(self.est[:2], dtype=float))
        self.brakes += 1

    def reinit(self, t: float, xy: np.ndarray) -> None:
        """x_m ← (xy, 0) [m, m/s] (or ``xy (4,)``: a whole state): a new mid-level piece; the reference
        restarts there."""
        x = np.asarray(xy, dtype=float)
        self.mid = x.copy() if x.shape == (4,) else np.array([x[0], x[1], 0.0, 0.0], dtype=float)
        self._start_at = None
        self.piece += 1
        self.last = None
        self.reference.restart(t, self.mid[:2])

    def start_sample(self, t: float) -> StartSample:
        """The state the bottom layer would start a move from now (``A1.start``): the error ξ against the
        reference at ``t``, ω − ω_d of the tracker's law, the plant's measured speed and x_m's speed."""
        ref = self.reference.evaluate(t + self.lead)
        e = self.est
        v, w = self.vw
        th = float(e[2])
        xi = (float(e[0]) - ref.p[0], float(e[1]) - ref.p[1], v * math.cos(th) - ref.dp[0],
              v * math.sin(th) - ref.dp[1])
        evaluate = getattr(self.tracker, "evaluate", None)
        werr = 0.0
        if evaluate is not None:
            werr = w - float(evaluate(UnicycleState(float(e[0]), float(e[1]), th, v, w), ref).omega_d)
        return StartSample(t, self.name, self.command, xi, werr, abs(v),
                           float(max(abs(self.mid[2]), abs(self.mid[3]))), self._turn())

    def _turn(self) -> float:
        """The angle [rad] between x_m's velocity and the direction from x_m to the command's target (the
        centre of C_pj the MPC steers to); 0 at rest (‖v_m‖∞ ≤ REST_SPEED) or without a target."""
        v = self.mid[2:]
        target = getattr(getattr(self.mpc, "sets", None), "target", None)
        if target is None or float(np.max(np.abs(v))) <= self.REST_SPEED:
            return 0.0
        cell = self.command[1]
        if cell not in self._targets:
            self._targets[cell] = np.asarray(target(cell), dtype=float)[:2]
        d = self._targets[cell] - self.mid[:2]
        nv, nd = float(np.hypot(*v)), float(np.hypot(*d))
        if nd < 1e-9:
            return 0.0
        return float(math.acos(max(-1.0, min(1.0, float(v @ d) / (nv * nd)))))

    # -- middle layer (every T) -------------------------------------------------------------------------
    def advance_model(self, t: float) -> None:
        """x_m reaches ``t``: the latest prediction's x[1] if it was made at t - T; measured mode takes the
        estimated position (keeping the model's velocity)."""
        last = self.last
        if last is not None and abs(self.last_t0 + self.period - t) < 1e-9:
            self.mid = np.array(last.states[1], dtype=float)
        if self.measured:
            self.mid = np.array([self.est[0], self.est[1], self.mid[2], self.mid[3]])

    def solve(self, t: float) -> Solve:
        """One MPC step for the effective transition with ``n = min(periods spent, N)``; on success the
        prediction goes to the reference and the period counts."""
        n = min(self.n, self.horizon)
        state = self.mid.copy()
        start = None
        if self.pending_start is not None and self.n == 0 and self.effective == self.command:
            start, self.pending_start = self.pending_start, None
        res = self.mpc.step(self.mid, self.effective, n)
        if res.success and self.holding and self.hold_at_rest and self._hold_at_rest(t):
            return Solve(self.name, t, self.effective, n, state, res, held=True, start=start)
        if res.success and self.gate is not None and self._gate(t, res):
            return Solve(self.name, t, self.effective, n, state, res, held=True, start=start)
        if res.success:
            self.last = res
            self.last_t0 = t
            self.reference.push(t, res.states)
            self.n += 1
        return Solve(self.name, t, self.effective, n, state, res, start=start)

    def _hold_at_rest(self, t: float) -> bool:
        """A team hold or a settle hold (the command's move waits in c_i): x_m brakes to rest where it is,
        x_m(t + T) = (p + T v, 0) (one double-integrator step with u = −v, |u| ≤ dv_max where x_m completed
        its move), and the reference follows that step — instead of the stay's MPC steering x_m towards the
        cell's target, which left it creeping (between the gate's rest and slow thresholds) when the move
        began, so the move started 90° off without a turn. Only where the braked state is in C_pi
        (``accept_hold``) and x_m is slow (‖v‖∞ ≤ SLOW_SPEED); otherwise the stay's MPC step is used (returns False)."""
        if self.measured or self.gate is None:
            return False
        v = self.mid[2:]
        if float(np.max(np.abs(v))) > min(self.SLOW_SPEED, self._dv_max) + 1e-12:
            return False  # a faster x_m is brought to rest by the stay's MPC (a one-step brake jolts the plant)
        braked = np.array([self.mid[0] + self.period * v[0], self.mid[1] + self.period * v[1], 0.0, 0.0])
        if self._accept_hold is not None and not self._accept_hold(self.effective[0], braked):
            return False
        held = np.array([self.mid, braked])
        self.last = _Held(held)
        self.last_t0 = t
        self.reference.push(t, held)
        self._start_at = None  # a held-back start waits for the move (a turn in progress or a park goes on)
        self.n += 1
        self.rest_holds += 1
        return True

    def _gate(self, t: float, res: Any) -> bool:
        """The heading gate at a period boundary (x_m at rest, the prediction moves it): hold and turn
        (returns True), or start the move now in the direction that needs less turning (returns False)."""
        gate = self.gate
        self._start_at = None  # a held-back start not handed over by now is decided again (below)
        v = self.mid[2:]
        psi = gate.direction(res.states[:, :2])
        at_rest = (abs(float(v[0])) <= self.REST_SPEED and abs(float(v[1])) <= self.REST_SPEED
                   and abs(self.vw[0]) <= self._v_min)  # x_m and the plant: a moving robot keeps tracking
        was_parked = self.parked
        self.parked = False
        slow = (psi is not None and not at_rest and abs(self.vw[0]) <= self._v_min
                and abs(float(v[0])) <= self.SLOW_SPEED and abs(float(v[1])) <= self.SLOW_SPEED)
        if slow and gate.target is None:
            # x_m creeps (it cannot be held without a jump) and the plant all but stands: no turn first, but
            # the tracker restarts in the direction that needs less turning instead of crossing v = 0
            decision = gate.decide(float(self.est[2]), psi)
            e = self.est
            v0 = -self._v_min if decision.reverse else self._v_min
            if was_parked or (self.tracker_direction() < 0) != decision.reverse:
                self.tracker.reset(UnicycleState(float(e[0]), float(e[1]), float(e[2]), v0, self.vw[1]))
                self.reversed_moves += bool(decision.reverse)
            return False
        if psi is None or not at_rest:
            # park: x_m rests and stays (its next sample within PARK_STEP), the plant rests within PARK_RADIUS
            # of it: the bottom layer holds still instead of running the feedback law at its v → 0 floor
            e = self.est
            if (at_rest and self.park and float(np.max(np.abs(res.states[1, :2] - self.mid[:2]))) <= self.PARK_STEP
                    and max(abs(float(e[0]) - self.mid[0]), abs(float(e[1]) - self.mid[1])) <= self.PARK_RADIUS):
                self.parked = True
                self.parked_periods += 1
                gate.target = None
                return False
            if gate.target is not None or was_parked:  # a turn or a park ends: the tracker takes over from rest
                gate.target = None
                self._start_tracker(self._start_reverse, 0.0)  # a held-back start keeps its direction
            self._start_reverse = False
            return False
        self.parked = False
        decision = gate.decide(float(self.est[2]), psi)
        braked = np.array([self.mid[0] + self.period * v[0], self.mid[1] + self.period * v[1], 0.0, 0.0])
        may_hold = self._accept_hold is None or self._accept_hold(self.effective[0], braked)
        self._start_reverse = False
        if decision.align and may_hold and self.n < self.horizon:
            gate.target = decision.heading
            self.last = _Held(np.array([self.mid, braked]))
            self.last_t0 = t
            self.reference.restart(t, self.mid[:2])
            self.n += 1
            self.turn_periods += 1
            return True
        if self.align_start and float(np.max(np.abs(res.states[1, :2] - res.states[0, :2]))) <= self.PARK_STEP:
            # heading-consistent restart: x_m's first predicted step is flat (p[1] = p[0] + T v[0], v[0] = 0 after
            # a hold), so the move begins at t + T. The gate keeps turning to the motion direction, and the
            # feedback law starts (control()) at t + T - u* αT/2, where the reference is at rest. A move whose
            # heading error exceeds the threshold but may not be held turns here too: x_m does not move yet
            gate.target = decision.heading
            self._start_reverse = bool(decision.reverse)
            self._start_at = t + self.period - self._start_lead
            self.start_periods += 1
            return False
        # the move starts from rest: the tracker's dynamic extension restarts in the chosen direction
        gate.target = None
        self._start_tracker(bool(decision.reverse), self.vw[1])
        return False

    def _start_tracker(self, reverse: bool, omega: float) -> None:
        """The feedback law takes over from rest at the estimate, forwards or in reverse: its speed state is
        seeded at ∓v_min, which the tracker's ``reset`` reads as a start from rest in that direction (v = 0
        with the smooth low-speed inverse); ``omega`` [rad/s] seeds its turn rate."""
        e = self.est
        v0 = -self._v_min if reverse else self._v_min
        self.tracker.reset(UnicycleState(float(e[0]), float(e[1]), float(e[2]), v0, omega))
        self.reversed_moves += bool(reverse)

    def tracker_direction(self) -> int:
        """+1 when the tracker's speed state drives forwards (or it has none), -1 backwards."""
        d = getattr(self.tracker, "direction", None)
        if d is not None:
            return -1 if d < 0 else 1
        vel = getattr(self.tracker, "velocity", None)
        return -1 if vel is not None and vel[0] < 0 else 1

    # -- bottom layer (every tracker period) -------------------------------------------------------------
    def control(self, t: float) -> tuple[Reference, UnicycleCommand, Any]:
        """(reference, (v, ω) command, wheel speeds) at ``t`` from the current estimate and wheel speeds."""
        ref = self.reference.evaluate(t + self.lead)
        e = self.est
        vw = self.vw
        gate = self.gate
        if self._start_at is not None and t >= self._start_at - 1e-9 and gate is not None:
            # the held-back start hands over: the robot faces the move and stands still, the reference is at rest
            self._start_at = None
            gate.target = None
            self._start_tracker(self._start_reverse, vw[1])
            self._start_reverse = False
        if self.parked:
            cmd = UnicycleCommand(0.0, 0.0)  # parked: x_m rests and the plant is at it
        elif gate is not None and gate.target is not None:
            cmd = gate.turn(float(e[2]))  # turning in place while x_m rests
        else:
            state = UnicycleState(float(e[0]), float(e[1]), float(e[2]), vw[0], vw[1])
            cmd = self.tracker.step(state, ref, t)
        ws = wheels_from_unicycle(cmd.v, cmd.omega, wheel_base=self._wheel_base, speed_max=self._speed_max)
        return ref, cmd, ws
