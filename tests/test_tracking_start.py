"""The bottom layer's start assumption A1.start (:mod:`hiercon_mj.tracking.start`).

Oracles: the Lyapunov matrix of one axis in closed form (AᵀP + PA = −I solved by hand), the level-set bound
against the exact solution of the error dynamics (scipy's matrix exponential, not the code under test),
and a closed-loop run where the planted old behaviour (moves start while the plant still rolls) is shown to
happen before its verdict is asserted.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from hiercon_mj.tracking.interpolator import DEVIATION_CONSTANT
from hiercon_mj.tracking.start import StartCondition, StartSample

DATA = Path(__file__).parent / "data"


def _cond(kp: float = 17.0, kd: float = 4.0, **kw: float) -> StartCondition:
    args = {"delta": 0.01, "alpha": 1.0, "period": 1.0, "dv_max": 0.05, "v_rest": 0.01, "rest_speed_mid": 4e-3,
            "slow_speed_mid": 0.02}
    args.update(kw)
    return StartCondition.derive(kp=kp, kd=kd, **args)


def _sample(xi: tuple[float, float, float, float], speed: float, mid_speed: float = 0.0) -> StartSample:
    return StartSample(0.0, "r", ("c11", "c12"), xi, 0.0, speed, mid_speed)


@pytest.mark.parametrize(("kp", "kd"), [(17.0, 4.0), (17.0, 1.6), (4.0, 4.0), (30.0, 2.0)])
def test_the_lyapunov_matrix_is_the_closed_form(kp: float, kd: float) -> None:
    """Per axis, P = [[a, b], [b, c]] with b = 1/(2 kp), c = (1 + 1/kp)/(2 kd), a = kp c + kd b (solved by hand
    from AᵀP + PA = −I, A = [[0, 1], [−kp, −kd]])."""
    b = 1.0 / (2.0 * kp)
    c = (1.0 + 1.0 / kp) / (2.0 * kd)
    a = kp * c + kd * b
    P = _cond(kp, kd).P
    assert P[0, 0] == pytest.approx(a) and P[1, 1] == pytest.approx(a)
    assert P[0, 2] == pytest.approx(b) and P[2, 2] == pytest.approx(c)
    assert P[0, 1] == pytest.approx(0.0, abs=1e-12)
    gain = c / (a * c - b * b)  # (P⁻¹)_00 of the 2 x 2 block
    assert _cond(kp, kd).level_gain == pytest.approx(gain)


def test_the_radius_is_delta_less_the_interpolator_bound() -> None:
    c = _cond()
    assert c.radius == pytest.approx(0.01 - DEVIATION_CONSTANT * 1.0 * 1.0 * 0.05)
    with pytest.raises(ValueError, match="delta"):
        _cond(delta=0.001)


@pytest.mark.parametrize(("kp", "kd"), [(17.0, 4.0), (17.0, 1.6), (30.0, 2.0)])
def test_the_level_set_bound_holds_on_the_exact_error_dynamics(kp: float, kd: float) -> None:
    """ξ(t) = exp(At) ξ0 (the error dynamics where the law is exact, ω = ω_d): max_t |e_i(t)| ≤ bound(ξ0),
    for 300 random ξ0; and the bound is tight: some ξ0 comes within 2 % of it (the ellipsoid touches it)."""
    cond = _cond(kp, kd)
    eye = np.eye(2)
    A = np.block([[np.zeros((2, 2)), eye], [-kp * eye, -kd * eye]])
    ts = np.linspace(0.0, 6.0, 1201)
    Phi = np.stack([expm(A * t) for t in ts])
    rng = np.random.default_rng(3)
    ratios = []
    for _ in range(300):
        xi0 = rng.normal(size=4) * np.array([0.004, 0.004, 0.02, 0.02])
        traj = Phi @ xi0
        peak = float(np.max(np.abs(traj[:, :2])))
        bound = cond.bound(xi0)
        assert peak <= bound * (1 + 1e-9)
        ratios.append(peak / bound)
    # the worst direction: ξ0 = P⁻¹ e_x scaled (the ellipsoid's extreme point along e_x) reaches it at t = 0
    d = np.linalg.solve(cond.P, np.array([1.0, 0.0, 0.0, 0.0]))
    assert float(np.max(np.abs((Phi @ d)[:, :2]))) == pytest.approx(cond.bound(d), rel=0.02)
    assert max(ratios) > 0.5


def test_a_move_from_rest_needs_the_plant_at_rest() -> None:
    """The issue's case: x_m at rest, the plant still rolling at 19.7 mm/s (> v_rest = 10 mm/s) → refused,
    although the certificate alone would pass; the same plant at 5 mm/s is accepted; a moving hand-over
    (x_m moving) is never refused (it is never held)."""
    cond = _cond()
    rolling = _sample((0.0, 0.0, 0.0197, 0.0), 0.0197)
    assert cond.certificate_margin(rolling) > 0
    assert cond.margin(rolling) < 0 and not cond.ready(rolling)
    assert cond.margin(rolling) == pytest.approx((0.01 - 0.0197) * cond.speed_gain)
    slow = _sample((0.001, 0.0, 0.005, 0.0), 0.005)
    assert cond.ready(slow) and cond.margin(slow) > 0
    moving = _sample((0.0, 0.0, 0.0197, 0.0), 0.1, mid_speed=0.05)
    assert not cond.from_rest(moving) and cond.ready(moving)
    far = _sample((0.0095, 0.0, 0.0, 0.0), 0.0)  # at rest but past r: the certificate refuses
    assert cond.margin(far) < 0


def _rolling(enforce: bool):
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.runner import run_experiment

    exp = load_experiment(DATA / "rolling_start.toml")
    exp = exp.replace(run=dataclasses.replace(exp.run, start_assumption=enforce, status_period=0.0))
    return run_experiment(exp, out_dir=None, figures=False)


@pytest.mark.slow
def test_advancing_while_the_plant_rolls_breaks_p1_and_the_start_assumption_keeps_it() -> None:
    """The planted old behaviour (``run.start_assumption = false``): first show the fault — a move from rest
    started while the plant rolled faster than v_rest — then that P1 breaks; with the assumption enforced the
    same scenario holds a robot for its start condition (settle holds happened), every move from rest starts
    inside the start set, and P1 holds."""
    old = _rolling(False)
    a1s = old.verdicts["A1.start"]
    assert not a1s.holds and a1s.extra["max_start_speed"] > 0.01  # the fault: a start while rolling
    assert not old.verdicts["P1"].holds and old.verdicts["P1"].margin < -0.005
    assert old.verdicts["P1"].first_violation_s >= a1s.first_violation_s
    new = _rolling(True)
    assert new.summary["metrics"]["settle_holds"] > 0
    assert new.verdicts["A1.start"].holds and new.verdicts["A1.start"].samples > 0
    assert new.verdicts["P1"].holds and new.verdicts["P1"].margin > 0.005
    assert new.summary["spec_satisfied"]
    assert math.isfinite(new.verdicts["A1.start"].margin)


def test_a_creeping_x_m_must_come_to_rest_first() -> None:
    """x_m between the gate's rest speed (4 mm/s) and its slow speed (20 mm/s): the gate would not turn the
    robot first, so the start is refused (negative margin) although the plant stands still at x_m."""
    cond = _cond()
    creeping = _sample((0.0, 0.0, 0.0, 0.0), 0.0, mid_speed=0.0046)
    assert cond.from_rest(creeping) and not cond.ready(creeping)
    assert cond.margin(creeping) == pytest.approx((4e-3 - 0.0046) * cond.speed_gain)
    assert cond.ready(_sample((0.0, 0.0, 0.0, 0.0), 0.0, mid_speed=0.0039))
    assert not cond.from_rest(_sample((0.0, 0.0, 0.0, 0.0), 0.0, mid_speed=0.021))


def _interleaving(order: bool):
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.runner import run_experiment

    exp = load_experiment(DATA / "interleaving.toml")
    exp = exp.replace(run=dataclasses.replace(exp.run, driver="ideal", order_moves=order, status_period=0.0))
    return run_experiment(exp, out_dir=None, figures=False)


@pytest.mark.slow
def test_a_mutual_exclusion_holds_at_every_instant_with_order_holds() -> None:
    """Generated scenario s1-0033 (``G !(a_1 & a_2)``): a plan step moves one robot out of the shared region a
    and the other into it; realised one cell change at a time, the second entered before the first had left
    (the fault, shown first: both robots in a-cells at once in the realised word, the spec broken while
    every contract holds). With order holds the entering robot waits: the spec holds on the realised word."""
    from hiercon_mj.spec import evaluate

    old = _interleaving(False)
    team = old.outcome.record.team_cells
    ws = old.components.workspace
    both = [t for t, cells in team if all(c is not None and ws.cell(c).label == "a" for c in cells)]
    assert both, "the fault did not happen: no instant with both robots in a"
    assert not old.summary["spec_satisfied"]
    new = _interleaving(True)
    assert new.summary["metrics"]["order_holds"] > 0
    team = new.outcome.record.team_cells
    assert not [t for t, cells in team if all(c is not None and ws.cell(c).label == "a" for c in cells)]
    assert new.summary["spec_satisfied"] and new.summary["verdict"] == "completed"
    assert evaluate("G !(a_1 & a_2)", [new.components.planner.valuation(c) for _, c in team if None not in c],
                    [new.components.planner.valuation(team[-1][1])])


def test_a_turn_rate_at_the_boundary_does_not_refuse_a_start_from_rest() -> None:
    """From rest the law takes over at the hand-over (ω_d = 0, ω ≈ 0): the sample's ω − ω_d (wheel-speed
    noise on the lab robot: 0.03–0.1 rad/s, measured) is not part of the verdict, although the full V would
    move the bound by sqrt(½ · 0.1² · (P⁻¹)_ii) = 46 mm; a moving hand-over's reported certificate keeps it."""
    cond = _cond()
    noisy = StartSample(0.0, "r", ("c11", "c12"), (0.0004, -0.0003, 0.0005, 0.0), 0.1, 0.0005, 0.0)
    assert cond.ready(noisy) and cond.radius - cond.bound(noisy.xi) > 0.007
    assert cond.margin(noisy) == pytest.approx(min(cond.radius - cond.bound(noisy.xi), 0.0095 * cond.speed_gain,
                                                   0.004 * cond.speed_gain))
    assert cond.certificate_margin(noisy) < -0.03
    assert cond.certificate_margin(noisy) == pytest.approx(
        cond.radius - math.sqrt((cond.lyapunov(noisy.xi) + 0.5 * 0.1**2) * cond.level_gain))


# -- A1.handover: a moving hand-over turns at most run.handover_max_turn_deg ---------------------------------


def _moving(turn: float, mid_speed: float = 0.025) -> StartSample:
    return StartSample(0.0, "r", ("c11", "c12"), (0.0, 0.0, 0.0, 0.0), 0.0, 0.06, mid_speed, turn)


def test_a_moving_hand_over_may_turn_at_most_max_turn() -> None:
    """Above the slow speed x_m moves (no start for the tracker): the move goes on when it turns at most
    ``max_turn`` from x_m's velocity, and waits (x_m brakes, the move then starts from rest) when sharper;
    the margin is ``max_turn - turn`` [rad]. The from-rest rules do not apply to it (plant at 60 mm/s)."""
    cond = _cond(max_turn=math.radians(30.0))
    straight, corner = _moving(math.radians(10.0)), _moving(math.radians(90.0))
    assert not cond.from_rest(straight) and not cond.from_rest(corner)
    assert cond.ready(straight) and not cond.ready(corner)
    assert cond.turn_margin(corner) == pytest.approx(math.radians(-60.0))
    assert cond.ready(_moving(math.radians(30.0)))  # the bound itself is allowed
    assert _cond().ready(corner)  # max_turn = π (the default): every moving hand-over goes on
    # at the slow speed x_m counts as creeping: the from-rest rules decide (refused: x_m must brake first)
    assert cond.from_rest(_moving(0.0, mid_speed=0.02)) and not cond.ready(_moving(0.0, mid_speed=0.02))
    with pytest.raises(ValueError, match="max_turn"):
        _cond(max_turn=4.0)


def test_the_hand_over_turn_is_the_angle_between_x_m_velocity_and_the_target_direction() -> None:
    """RobotStack._turn against a closed form: x_m at (0.1, 0.1) moving along +x, targets straight ahead,
    at 90° (+y), behind (180°) and at atan2(1, 2); at rest it is 0."""
    from types import SimpleNamespace

    from hiercon_mj.runtime.stack import RobotStack

    targets = {"ahead": (0.5, 0.1), "left": (0.1, 0.6), "behind": (-0.3, 0.1), "oblique": (0.5, 0.3)}
    stack = RobotStack.__new__(RobotStack)  # only the attributes _turn reads
    stack.mpc = SimpleNamespace(sets=SimpleNamespace(target=lambda c: np.array([*targets[c], 0.0, 0.0])))
    stack._targets = {}
    stack.mid = np.array([0.1, 0.1, 0.03, 0.0])
    expected = {"ahead": 0.0, "left": math.pi / 2, "behind": math.pi, "oblique": math.atan2(0.2, 0.4)}
    for cell, angle in expected.items():
        stack.command = ("c0", cell)
        assert stack._turn() == pytest.approx(angle, abs=1e-12), cell
    stack.mid = np.array([0.1, 0.1, 0.003, 0.0])  # below REST_SPEED: at rest, no turn
    assert stack._turn() == 0.0


def _moving_turn(turn_deg: float):
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.runner import run_experiment

    exp = load_experiment(DATA / "moving_turn.toml")
    exp = exp.replace(run=dataclasses.replace(exp.run, handover_max_turn_deg=turn_deg, duration=74.0,
                                              status_period=0.0))
    return run_experiment(exp, out_dir=None, figures=False)


@pytest.mark.slow
def test_a_moving_hand_over_into_a_turn_breaks_p1_on_mujoco_and_the_rule_keeps_it() -> None:
    """The planted old behaviour (``handover_max_turn_deg = 180``, every moving hand-over goes on): first the
    fault — a move began while x_m moved, turning more than 30° from its velocity, before P1's first
    violation — then P1 breaks on the nominal MuJoCo robot. With the rule (30°) that move waits in its cell
    while x_m brakes (settle holds), no moving hand-over turns more than 30°, and P1 holds."""
    old = _moving_turn(180.0)
    ho = old.verdicts["A1.handover"]
    assert ho.samples > 0 and math.pi - ho.margin > math.radians(60.0)  # the fault: a 90° moving hand-over
    p1 = old.verdicts["P1"]
    assert not p1.holds and p1.first_violation_s > 70.0
    new = _moving_turn(30.0)
    assert new.summary["metrics"]["settle_holds"] > 0
    assert new.verdicts["A1.handover"].holds and new.verdicts["A1.handover"].margin >= 0
    assert new.verdicts["A1.start"].holds and new.verdicts["A1.start"].samples > 0
    assert new.verdicts["P1"].holds and new.verdicts["P1"].margin > 0.003
