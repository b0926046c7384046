"""Feedback linearization + backstepping (appendix C, corrected): P, the law, V̇, convergence, v → 0."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hiercon_mj.drivers.ideal import IdealDriver, arc_step
from hiercon_mj.tracking import (
    DynamicUnicycle,
    FeedbackLinearizationTracker,
    GoToPointController,
    Reference,
    StreamingInterpolator,
    Tracker,
    TrackingConfig,
    UnicycleCommand,
    UnicycleState,
    lyapunov_matrix,
    make_tracker,
    wheels_from_unicycle,
)


def circle(t: float, *, r: float = 0.3, w: float = 0.5) -> Reference:
    """A circle of radius r [m] at rate w [rad/s]: every derivative in closed form."""
    c, s = math.cos(w * t), math.sin(w * t)
    return Reference(t, (r * c, r * s), (-r * w * s, r * w * c), (-r * w * w * c, -r * w * w * s),
                     (r * w**3 * s, -r * w**3 * c))


def test_P_solves_the_lyapunov_equation_with_python_controls_convention():
    kp, kd = 17.0, 1.6
    P = lyapunov_matrix(kp, kd)
    eye = np.eye(2)
    A = np.block([[np.zeros((2, 2)), eye], [-kp * eye, -kd * eye]])
    np.testing.assert_allclose(A.T @ P + P @ A, -np.eye(4), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    # closed form of the 2×2 block problem: b = 1/(2kp), c = (b + 1/2)/kd, a = kp c + kd b
    b = 1 / (2 * kp)
    c = (b + 0.5) / kd
    a = kp * c + kd * b
    np.testing.assert_allclose(P, np.kron(np.array([[a, b], [b, c]]), eye), rtol=1e-12)
    # python-control's lyap(A, Q) is A X + X Aᵀ + Q = 0: with Aᵀ it is the same P (an independent solver),
    # without the transpose the answer would differ
    import control

    np.testing.assert_allclose(control.lyap(A.T, np.eye(4)), P, rtol=1e-10, atol=1e-12)
    wrong = control.lyap(A, np.eye(4))
    assert np.abs(A.T @ wrong + wrong @ A + np.eye(4)).max() > 0.1


@pytest.mark.parametrize("low_speed", ["smooth", "floor"])
def test_law_matches_the_sympy_derivation(low_speed):
    """ω̇_d by SymPy's chain rule (independent of the hand derivation), also inside the v_min floor."""
    pytest.importorskip("sympy")
    from hiercon_mj.tracking.symbolic import SymbolicLaw

    cfg = TrackingConfig(low_speed=low_speed)
    sym = SymbolicLaw(cfg)
    tracker = FeedbackLinearizationTracker(cfg)
    rng = np.random.default_rng(0)
    for i in range(40):
        x, y, th, v, w = rng.normal(size=5) * (0.3, 0.3, 2.0, 0.2, 1.0)
        if i % 4 == 0:
            v = rng.uniform(-0.009, 0.009)
        ref = Reference(0.0, *(tuple(rng.normal(size=2) * 0.2) for _ in range(4)))
        a, alpha, *_rest, singular = tracker.law(x, y, th, v, w, ref)
        a_s, alpha_s = sym(x, y, th, v, w, ref)
        assert singular == (abs(v) < cfg.v_min)
        assert a == pytest.approx(a_s, rel=1e-12, abs=1e-12)
        assert alpha == pytest.approx(alpha_s, rel=1e-10, abs=1e-9)


def _closed_loop(reference, x0: UnicycleState, t_end: float, cfg: TrackingConfig):
    """Continuous-time closed loop (law at every solver stage) plus ∫ V̇_formula dt as a 6th state."""
    tracker = FeedbackLinearizationTracker(cfg)

    def rhs(t, z):
        s = UnicycleState(*z[:5])
        out = tracker.evaluate(s, reference(t))
        d = DynamicUnicycle.derivative(s, out.a, out.alpha)
        return [*d, out.lyapunov_rate]

    sol = solve_ivp(rhs, (0.0, t_end), [x0.x, x0.y, x0.theta, x0.v, x0.omega, 0.0], rtol=1e-11, atol=1e-12,
                    dense_output=True, method="DOP853")
    assert sol.success
    return tracker, sol


@pytest.mark.parametrize("which", ["circle", "interpolated"])
def test_lyapunov_function_decreases_at_the_predicted_rate(which):
    """V(t) - V(0) = ∫ (-|ξ|² - σ/2 (ω - ω_d)²) dt along the ideal closed loop, and V decreases (the
    thesis's 1/v: the identity is exact above the floor; the smooth inverse differs from 1/v by (v_min/v)⁴)."""
    cfg = TrackingConfig(low_speed="floor")
    if which == "circle":
        reference = circle
        x0 = UnicycleState(0.33, -0.02, 1.4, 0.12, 0.3)
    else:
        rng = np.random.default_rng(1)
        pts, vel = [np.array([0.0, 0.0])], [np.array([0.1, 0.02])]
        for _ in range(10):
            pts.append(pts[-1] + vel[-1])
            vel.append(vel[-1] + rng.uniform(-0.05, 0.05, 2))
        interp = StreamingInterpolator(1.0, 1.0)
        interp.push(0.0, np.array(pts), np.array(vel))
        reference = interp.evaluate
        x0 = UnicycleState(0.01, -0.015, 0.3, 0.08, 0.0)
    tracker, sol = _closed_loop(reference, x0, 6.0, cfg)
    ts = np.linspace(0.0, 6.0, 241)
    V = []
    for t in ts:
        z = sol.sol(t)
        s = UnicycleState(*z[:5])
        assert abs(s.v) >= cfg.v_min  # the guard never acts here, so the identity is exact
        V.append(tracker.evaluate(s, reference(t)).lyapunov)
    V = np.array(V)
    integral = np.array([sol.sol(t)[5] for t in ts])
    np.testing.assert_allclose(V - V[0], integral, atol=1e-7 * V[0])
    assert np.all(np.diff(V) < 0)
    assert V[-1] < 0.05 * V[0]


def test_the_printed_last_factor_breaks_the_identity():
    """The check above has teeth: with appendix C's printed ẍ_d in place of x_d''' it fails."""
    cfg = TrackingConfig()

    def printed(t: float) -> Reference:
        r = circle(t)
        return Reference(t, r.p, r.dp, r.ddp, r.ddp)  # only ω̇_d reads dddp

    tracker, sol = _closed_loop(printed, UnicycleState(0.33, -0.02, 1.4, 0.12, 0.3), 6.0, cfg)
    ts = np.linspace(0.0, 6.0, 61)
    V = np.array([tracker.evaluate(UnicycleState(*sol.sol(t)[:5]), circle(t)).lyapunov for t in ts])
    integral = np.array([sol.sol(t)[5] for t in ts])
    assert np.abs(V - V[0] - integral).max() > 1e-3 * V[0]


def _run_pipeline(tracker, interp, start: UnicycleState, t_end: float, cfg: TrackingConfig):
    """The real pipeline: tracker → wheel map → IdealDriver (exact unicycle), at the tracker period."""
    drv = IdealDriver(["r"], observation_period=0.01, command_period=0.01, integration_step=0.001)
    obs = drv.reset(poses={"r": (start.x, start.y, start.theta)})
    tracker.reset(start)
    errors, commands = [], []
    t = 0.0
    for k in range(round(t_end / cfg.period)):
        t = k * cfg.period
        x, y, th = obs.robots["r"].pose
        ref = interp.evaluate(t)
        cmd = tracker.step(UnicycleState(x, y, th), ref, t)
        commands.append(cmd)
        errors.append(math.hypot(x - ref.p[0], y - ref.p[1]))
        ws = wheels_from_unicycle(cmd.v, cmd.omega, wheel_base=cfg.wheel_base, speed_max=cfg.wheel_speed_max)
        drv.command({"r": ws})
        drv.wait_until(t + cfg.period)
        obs = drv.observe()
    return np.array(errors), commands


def test_tracking_error_converges_on_the_ideal_driver_at_20_hz():
    cfg = TrackingConfig()
    rng = np.random.default_rng(2)
    p, v = np.array([0.2, 0.6]), np.array([0.05, 0.0])
    pts, vel = [p], [v]
    for _ in range(20):
        p = p + v
        v = np.clip(v + rng.uniform(-0.05, 0.05, 2), -0.2, 0.2)
        pts.append(p)
        vel.append(v)
    interp = StreamingInterpolator(1.0, cfg.alpha)
    interp.push(0.0, np.array(pts), np.array(vel))
    errors, commands = _run_pipeline(FeedbackLinearizationTracker(cfg), interp, UnicycleState(0.2, 0.58, 0.5),
                                     15.0, cfg)
    assert errors[0] > 0.019
    assert errors[-40:].max() < 2e-3  # last 2 s within 2 mm (sampled at 20 Hz, ZOH commands)
    assert np.all(np.isfinite([c.v for c in commands]))


def test_sampled_tracker_on_the_dynamic_unicycle_follows_a_circle():
    """'measured' velocity source on the plant of eq. 5-6 with (a, α) held over each period."""
    cfg = TrackingConfig(velocity_source="measured", period=0.01)
    tracker = FeedbackLinearizationTracker(cfg)
    s = UnicycleState(0.32, 0.0, 1.5, 0.1, 0.0)
    tracker.reset(s)
    Vs = []
    for k in range(800):
        t = k * cfg.period
        tracker.step(s, circle(t), t)
        out = tracker.last
        Vs.append(out.lyapunov)
        s = DynamicUnicycle.step(s, out.a, out.alpha, cfg.period)
    Vs = np.array(Vs)
    assert Vs[-1] < 1e-3 * Vs[0]
    # sampled-data: V decreases from step to step wherever it is not at rounding level
    big = Vs[:-1] > 1e-6 * Vs[0]
    assert np.all(np.diff(Vs)[big] < 0)


def test_dynamic_extension_integrates_a_and_alpha():
    cfg = TrackingConfig(kd=1.6)  # the thesis's gains: the step's alpha stays inside the integrator's clamp
    tracker = FeedbackLinearizationTracker(cfg)
    s = UnicycleState(0.0, 0.0, 0.0, 0.05, 0.1)
    tracker.reset(s)
    ref = circle(0.0)
    c0 = tracker.step(s, ref, 0.0)
    assert c0.v == pytest.approx(0.05 + c0.a * cfg.period / 2)
    assert c0.omega == pytest.approx(0.1 + c0.alpha * cfg.period / 2)
    tracker.step(s, ref, 0.03)
    v, w = tracker.velocity
    assert v == pytest.approx(0.05 + c0.a * 0.03)
    assert w == pytest.approx(0.1 + c0.alpha * 0.03)
    with pytest.raises(ValueError, match="earlier than the previous step"):
        tracker.step(s, ref, 0.01)


def test_singularity_guard_acts_and_is_reported():
    cfg = TrackingConfig(low_speed="floor")
    tracker = FeedbackLinearizationTracker(cfg)
    s = UnicycleState(0.0, 0.0, 0.0, 0.0, 0.0)
    tracker.reset(s)
    assert tracker.velocity[0] == cfg.v_min  # starts at the thesis's 0.01 m/s
    ref = Reference(0.0, (0.0, 0.01), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))  # lateral error, v small
    # force v_c below the floor through a braking acceleration
    tracker._v = 0.004
    cmd = tracker.step(s, ref, 0.0)
    assert cmd.singular and tracker.singular_steps == 1
    assert math.isfinite(cmd.omega) and math.isfinite(cmd.alpha)
    # the floored ω_d = n·r / v_min (sign of v kept), r = -Kp e
    assert tracker.last.omega_d == pytest.approx(cfg.kp * 0.01 / cfg.v_min)
    tracker.reset(UnicycleState(0, 0, 0, 0.2, 0))
    assert not tracker.step(UnicycleState(0, 0, 0), ref, 0.0).singular


def test_make_tracker_by_mode():
    fl = make_tracker(TrackingConfig())
    goto = make_tracker(TrackingConfig(mode="hardware"))
    assert isinstance(fl, FeedbackLinearizationTracker) and isinstance(goto, GoToPointController)
    for tracker in (fl, goto):
        assert isinstance(tracker, Tracker)
        tracker.reset(UnicycleState(0.0, 0.0, 0.0))
        cmd = tracker.step(UnicycleState(0.0, 0.0, 0.0), circle(0.0), 0.0)
        assert isinstance(cmd, UnicycleCommand)


class _RecedingHorizon:
    """A stand-in middle layer: every T a 15-step double-integrator prediction from the model state
    (a saturated PD towards a target, |u| <= 0.05 m/s), pushed into a StreamingInterpolator."""

    def __init__(self, alpha: float) -> None:
        self.interp = StreamingInterpolator(1.0, alpha)
        self.p, self.v, self.k = np.array([0.2, 0.6]), np.zeros(2), -1
        self.target = np.array([0.6, 0.4])

    def evaluate(self, t: float) -> Reference:
        while self.k + 1 <= t + 1e-9:
            self.k += 1
            p, v = self.p.copy(), self.v.copy()
            pts, vel = [p], [v]
            for _ in range(15):
                u = np.clip(0.08 * (self.target - p) - 0.5 * v, -0.05, 0.05)
                p, v = p + v, v + u
                pts.append(p)
                vel.append(v)
            self.interp.push(float(self.k), np.array(pts), np.array(vel))
            assert self.interp.handover_gap < 1e-12  # consistent predictions
            self.p, self.v = pts[1], vel[1]
        return self.interp.evaluate(t)


@pytest.mark.parametrize("theta0", [0.0, 1.0, 2.5, -2.0])
def test_streaming_closed_loop_from_rest(theta0):
    """The thesis's start: at rest (v seeded at v_min) on the first point, any heading, pushes every T.

    With the thesis's gains (Kd = 1.6) and its floor (``low_speed = "floor"``: the v_min seed turns the robot
    at rest towards the reference; the smooth inverse turns nothing at rest and leaves that to the heading
    gate): the bare tracker, no heading gate (the runtime's default Kd = 4.0 is chosen for the whole
    hierarchy with its gate, see the README)."""
    cfg = TrackingConfig(kd=1.6, low_speed="floor")
    tracker = FeedbackLinearizationTracker(cfg)
    errors, commands = _run_pipeline(tracker, _RecedingHorizon(cfg.alpha), UnicycleState(0.2, 0.6, theta0),
                                     30.0, cfg)
    assert errors.max() < 5e-3  # inside the 1 cm tracking ball all along
    assert errors[100:].max() < 1e-3  # after 5 s
    assert errors[-100:].max() < 1e-5
    # the reference comes to rest at the target, so the v_min floor acts there, and is counted
    assert tracker.singular_steps == sum(c.singular for c in commands) > 0


def test_dynamic_unicycle_step_matches_a_fine_ode_solution():
    s = UnicycleState(0.1, -0.2, 0.4, 0.2, -0.7)
    a, alpha, dt = 0.3, 1.1, 0.05
    got = DynamicUnicycle.step(s, a, alpha, dt)
    sol = solve_ivp(lambda t, z: DynamicUnicycle.derivative(UnicycleState(*z), a, alpha), (0, dt),
                    [s.x, s.y, s.theta, s.v, s.omega], rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose([got.x, got.y, got.theta, got.v, got.omega], sol.y[:, -1], atol=1e-10)
    # no inputs: the exact arc
    got = DynamicUnicycle.step(s, 0.0, 0.0, 0.05)
    x, y, th = arc_step(s.x, s.y, s.theta, s.v, s.omega, 0.05)
    np.testing.assert_allclose([got.x, got.y, got.theta], [x, y, th], atol=1e-12)
    with pytest.raises(ValueError, match="`dt`"):
        DynamicUnicycle.step(s, 0.0, 0.0, -1.0)


def test_config_validation_names_the_field():
    from hiercon_mj.config import from_mapping
    from hiercon_mj.errors import ConfigError

    with pytest.raises(ConfigError, match="`kp` must be a positive number"):
        from_mapping(TrackingConfig, {"kp": -1.0})
    with pytest.raises(ConfigError, match="`alpha` must be in"):
        from_mapping(TrackingConfig, {"alpha": 1.5})
