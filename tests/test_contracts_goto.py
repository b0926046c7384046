"""P1.hw, the go-to-point controller's promise: the lag bound against closed forms and a simulated chase.

Oracles: the unsaturated, facing chase ḋ = −λ d has the steady lag step / (e^{λT} − 1) (closed form); the
turn time of ω = sat(k_ω φ, ω_max) by hand; and an ideal unicycle running the real go-to-point law
(:class:`~hiercon_mj.tracking.goto.GoToPointController`, integrated here at 1 ms) behind random target
sequences, whose boundary errors must stay under the derived bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiercon_mj.contracts.goto import GotoLaw, check_goto, lag_bound
from hiercon_mj.tracking import TrackingConfig, UnicycleState
from hiercon_mj.tracking.goto import GoToPointController
from hiercon_mj.tracking.interpolator import Reference

FAST = GotoLaw(2.0, 1e6, 0.3, 1e3, 1e9, 0.0)  # turns take no time, no speed cap: the pure cos² chase


def test_the_pure_chase_is_the_closed_form() -> None:
    """No turn time and no cap: D* = Δ̄ / (e^{λT} − 1) with λ = k_v cos² φ_th; k_a adds (k_a − 1) Δ̄."""
    T, step = 0.5, 0.08
    lam = 2.0 * math.cos(0.3) ** 2
    fixed = step / math.expm1(lam * T)
    assert lag_bound(step, period=T, lookahead=1, law=FAST, turn_s=0.0) == pytest.approx(fixed, rel=1e-6)
    assert lag_bound(step, period=T, lookahead=3, law=FAST, turn_s=0.0) == pytest.approx(fixed + 2 * step, rel=1e-6)


def test_the_turn_time_by_hand() -> None:
    law = GotoLaw(2.0, 6.0, 0.6, 0.3, 10.0, 0.005)
    # from π: saturated at 10 rad/s down to φ = 10/6, then exponential at rate 6 down to 0.6
    assert law.turn_time(math.pi) == pytest.approx((math.pi - 10 / 6) / 10 + math.log((10 / 6) / 0.6) / 6)
    assert law.turn_time(1.0) == pytest.approx(math.log(1.0 / 0.6) / 6)
    assert law.turn_time(0.5) == 0.0


def test_the_decay_is_linear_under_the_cap_then_exponential() -> None:
    law = GotoLaw(2.0, 6.0, 0.6, 0.3, 10.0, 0.0)
    c = math.cos(0.6)
    lam, s = 2.0 * c * c, 0.3 * c
    d_c = s / lam
    assert law.decay(d_c + 0.05, 0.05 / s) == pytest.approx(d_c)
    assert law.decay(d_c, 0.4) == pytest.approx(d_c * math.exp(-lam * 0.4))
    assert law.decay(0.2, 0.0) == 0.2


@pytest.mark.slow
def test_a_controller_that_cannot_keep_up_has_no_bound() -> None:
    slow = GotoLaw(2.0, 6.0, 0.6, 0.05, 10.0, 0.0)  # 0.05 m/s cap: under 25 mm per 0.5 s period
    assert lag_bound(0.08, period=0.5, lookahead=1, law=slow) == math.inf
    assert lag_bound(0.08, period=0.5, lookahead=1, law=GotoLaw(2.0, 1.0, 0.6, 0.3, 10.0)) == math.inf  # k_ω < k_v


def _chase(law: GotoLaw, targets: np.ndarray, T: float, dt: float = 1e-3, theta0: float = 0.0):
    """The real go-to-point law on an exact unicycle, target g_k = targets[k + 1] during period k."""
    cfg = TrackingConfig(mode="hardware", goto_k_v=law.k_v, goto_k_omega=law.k_omega,
                         goto_rotate_threshold=law.rotate_threshold, goto_v_max=law.v_max,
                         goto_omega_max=law.omega_max, goto_tolerance=max(law.tolerance, 1e-6))
    ctl = GoToPointController(cfg)
    x, y, th = float(targets[0, 0]), float(targets[0, 1]), theta0
    t_all, xy, heading = [], [], []
    n = round(T / dt)
    for k in range(len(targets) - 1):
        g = targets[k + 1]
        heading.append(th)
        for i in range(n):
            t_all.append(k * T + i * dt)
            xy.append((x, y))
            cmd = ctl.step(UnicycleState(x, y, th, 0.0, 0.0), Reference(0.0, (float(g[0]), float(g[1]))), 0.0)
            x += cmd.v * math.cos(th) * dt
            y += cmd.v * math.sin(th) * dt
            th += cmd.omega * dt
    t_all.append((len(targets) - 1) * T)
    xy.append((x, y))
    heading.append(th)
    return np.array(t_all), np.array(xy), np.arange(len(targets)) * T, targets, np.array(heading)


@pytest.mark.parametrize("seed", range(6))
def test_random_target_sequences_stay_within_the_bound(seed: int) -> None:
    """Random walks of the target (steps up to 80 mm, direction changes up to 180°): every boundary error of
    the simulated law is within its bound, worst case and along the run, and nothing grows between."""
    rng = np.random.default_rng(seed)
    law = GotoLaw(2.0, 6.0, 0.6, 0.3, 10.0, 0.005)
    T = 0.5
    ang = np.cumsum(rng.uniform(-math.pi, math.pi, 40) * (rng.random(40) < 0.3))
    steps = rng.uniform(0.0, 0.08, 40)
    pts = np.vstack([[0.0, 0.0], np.cumsum(np.column_stack([steps * np.cos(ang), steps * np.sin(ang)]), axis=0)])
    t, xy, mt, mxy, hd = _chase(law, pts, T, theta0=float(rng.uniform(-math.pi, math.pi)))
    along = check_goto(t, xy, mt, mxy, period=T, lookahead=1, law=law, mid_heading=hd)
    worst = check_goto(t, xy, mt, mxy, period=T, lookahead=1, law=law)
    assert along.holds, along.detail
    assert worst.holds, worst.detail
    assert along.extra["epsilon_hw"] <= worst.extra["epsilon_hw"] + 1e-12
    assert along.extra["max_between_growth"] <= 1e-3


def test_a_slow_controller_fails_against_the_geometry_instead_of_loosening_it() -> None:
    """k_v = 0.3: its derived lag exceeds the geometric limit, so P1.hw fails although every boundary error
    is within the (huge) derived bound."""
    law = GotoLaw(0.3, 6.0, 0.6, 0.3, 10.0, 0.005)
    T = 0.5
    pts = np.column_stack([np.arange(30) * 0.07, np.zeros(30)])
    t, xy, mt, mxy, hd = _chase(law, pts, T)
    free = check_goto(t, xy, mt, mxy, period=T, lookahead=1, law=law, mid_heading=hd)
    assert free.holds and free.extra["epsilon_hw"] > 0.115
    v = check_goto(t, xy, mt, mxy, period=T, lookahead=1, law=law, mid_heading=hd, epsilon_geo=0.115)
    assert not v.holds and "too slow" in v.detail and v.margin < 0


def test_a_robot_that_stops_violates_it_at_the_right_boundary() -> None:
    law = GotoLaw(2.0, 6.0, 0.6, 0.3, 10.0, 0.005)
    T = 0.5
    pts = np.column_stack([np.arange(30) * 0.05, np.zeros(30)])
    t, xy, mt, mxy, _ = _chase(law, pts, T)
    stop = np.searchsorted(t, 6.0)
    xy[stop:] = xy[stop]  # the robot stops at t = 6 s while x_m goes on
    v = check_goto(t, xy, mt, mxy, period=T, lookahead=1, law=law)
    eps = v.extra["epsilon_hw"]
    errs = np.abs(xy[np.searchsorted(t, mt).clip(0, len(t) - 1), 0] - mxy[:, 0])
    first = float(mt[np.flatnonzero(errs > eps)[0]])
    assert not v.holds and v.first_violation_s == pytest.approx(first)


def test_driving_away_between_boundaries_is_a_violation() -> None:
    law = GotoLaw(2.0, 6.0, 0.6, 0.3, 10.0, 0.005)
    T = 0.5
    pts = np.column_stack([np.arange(12) * 0.05, np.zeros(12)])
    t, xy, mt, mxy, hd = _chase(law, pts, T)
    sel = (t > 2.1) & (t < 2.3)
    xy[sel, 0] -= 0.01  # a 10 mm step back, away from the target, inside one period: the distance grows
    v = check_goto(t, xy, mt, mxy, period=T, lookahead=1, law=law, mid_heading=hd)
    assert not v.holds and v.extra["max_between_growth"] > 0.005
    assert 2.1 <= v.first_violation_s <= 2.3


def test_bad_arguments_are_named() -> None:
    law = GotoLaw(2.0, 6.0, 0.6, 0.3, 10.0)
    with pytest.raises(ValueError, match="lookahead"):
        lag_bound(0.1, period=0.5, lookahead=0, law=law)
    with pytest.raises(ValueError, match="period"):
        lag_bound(0.1, period=0.0, lookahead=1, law=law)
    with pytest.raises(ValueError, match="rotate_threshold"):
        GotoLaw(2.0, 6.0, 2.0, 0.3, 10.0)


@pytest.mark.slow
@pytest.mark.parametrize(("k_v", "holds"), [(2.0, True), (0.3, False)])
def test_hardware_mode_with_a_slow_controller_fails_p1hw(k_v: float, holds: bool) -> None:
    """lab_case1 on the ideal plant: the shipped gain keeps P1.hw; ``goto_k_v = 0.3`` lags ~200 mm (most of
    a 250 mm cell) and fails it — its derived lag exceeds the geometric limit — instead of the tolerance
    growing with the controller's slowness (it used to reach 473 mm and pass)."""
    import dataclasses
    from pathlib import Path

    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.runner import run_experiment

    exp = load_experiment(Path(__file__).resolve().parents[1] / "experiments" / "lab_case1.toml")
    exp = exp.replace(run=dataclasses.replace(exp.run, driver="ideal", status_period=0.0),
                      tracking=dataclasses.replace(exp.tracking, goto_k_v=k_v))
    v = run_experiment(exp, out_dir=None, figures=False).verdicts["P1.hw"]
    assert v.holds is holds, v.detail
    if not holds:
        assert v.extra["max_boundary_error"] > 0.15 and v.extra["epsilon_hw"] > v.extra["epsilon_geo"]
        assert "too slow" in v.detail
    else:
        assert v.extra["epsilon_hw"] < v.extra["epsilon_geo"]
