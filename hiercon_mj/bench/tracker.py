"""``hiercon bench tracker``: one bottom-layer step (interpolator evaluation + control law + dynamic
extension), ours (pure-Python float math) against the same law lambdified from SymPy (the thesis's
approach), in the same process on the same recorded closed-loop states. Goal: ≤ 50 µs per step.

The states come from one closed-loop run of our tracker on the ideal unicycle (20 Hz, 15 s, a
mid-level prediction of 15 points from a seeded double integrator); the timed loops replay them, so both
implementations see identical inputs, and the benchmark reports the largest difference between their
commands (they implement the same law, so it must be at rounding level).
"""

from __future__ import annotations

import math

import numpy as np

from hiercon_mj.bench import BenchResult, median, p95, time_calls
from hiercon_mj.drivers.ideal import arc_step
from hiercon_mj.errors import HierconError
from hiercon_mj.tracking.config import TrackingConfig
from hiercon_mj.tracking.feedback import FeedbackLinearizationTracker
from hiercon_mj.tracking.interpolator import Reference, StreamingInterpolator
from hiercon_mj.tracking.unicycle import UnicycleState

_NAN4 = (math.nan, math.nan, math.nan, math.nan)


class _SympyTracker(FeedbackLinearizationTracker):
    """Our tracker's bookkeeping with the law replaced by the SymPy-lambdified one."""

    def __init__(self, config: TrackingConfig, *, modules: object = None) -> None:
        from hiercon_mj.tracking.symbolic import SymbolicLaw

        super().__init__(config)
        self._sym = SymbolicLaw(config, modules=modules)

    def law(self, x: float, y: float, theta: float, v: float, omega: float, ref: Reference) -> tuple:
        a, alpha = self._sym(x, y, theta, v, omega, ref)
        return a, alpha, math.nan, math.nan, _NAN4, abs(v) < self._vmin


def _scenario(cfg: TrackingConfig, *, seed: int = 0, period: float = 1.0, horizon: int = 15):
    """A seeded double-integrator prediction and the closed-loop states our tracker visits on it."""
    rng = np.random.default_rng(seed)
    p = np.array([0.2, 0.6])
    vel = np.array([0.05, 0.0])
    pts, vels = [p.copy()], [vel.copy()]
    for _ in range(horizon):
        p = p + period * vel
        vel = np.clip(vel + rng.uniform(-0.05, 0.05, size=2), -0.25, 0.25)
        pts.append(p.copy())
        vels.append(vel.copy())
    interp = StreamingInterpolator(period, cfg.alpha)
    interp.push(0.0, np.array(pts), np.array(vels))
    tracker = FeedbackLinearizationTracker(cfg)
    state = UnicycleState(0.2, 0.59, 0.0, 0.05, 0.0)
    tracker.reset(state)
    n = round(horizon * period / cfg.period)
    records = []
    x, y, th = state.x, state.y, state.theta
    for k in range(n):
        t = k * cfg.period
        st = UnicycleState(x, y, th)
        records.append((st, t))
        cmd = tracker.step(st, interp.evaluate(t), t)
        x, y, th = arc_step(x, y, th, cmd.v, cmd.omega, cfg.period)
    return interp, state, records


def _replay(interp: StreamingInterpolator, tracker: FeedbackLinearizationTracker, start: UnicycleState,
            records: list) -> list:
    tracker.reset(start)
    evaluate, step = interp.evaluate, tracker.step
    out = []
    for st, t in records:
        out.append(step(st, evaluate(t), t))
    return out


def run(*, quick: bool = False) -> BenchResult:
    """Per-step times [ms]: ours vs the SymPy-lambdified law; rows also split interpolator / law costs.

    Raises:
        HierconError: SymPy (the baseline; in the ``test`` extra) is not installed.
    """
    try:
        import sympy  # noqa: F401
    except ImportError as exc:
        raise HierconError("`hiercon bench tracker` needs SymPy for its baseline: install the `test` extra") from exc
    cfg = TrackingConfig()
    interp, start, records = _scenario(cfg)
    n = len(records)
    ours = FeedbackLinearizationTracker(cfg)
    base = _SympyTracker(cfg)
    repeat = 3 if quick else 30
    t_ours = [x / n for x in time_calls(lambda: _replay(interp, ours, start, records), repeat=repeat)]
    t_base = [x / n for x in time_calls(lambda: _replay(interp, base, start, records), repeat=repeat)]
    cmd_ours = _replay(interp, ours, start, records)
    cmd_base = _replay(interp, base, start, records)
    diff = max(max(abs(a.v - b.v), abs(a.omega - b.omega)) for a, b in zip(cmd_ours, cmd_base, strict=True))

    times = [t for _, t in records]
    t_interp = [x / n for x in time_calls(lambda: [interp.evaluate(t) for t in times], repeat=repeat)]
    refs = [interp.evaluate(t) for t in times]
    law = ours.law
    pairs = [(st, r) for (st, _), r in zip(records, refs, strict=True)]
    t_law = [x / n for x in time_calls(lambda: [law(s.x, s.y, s.theta, 0.1, 0.2, r) for s, r in pairs],
                                       repeat=repeat)]
    sym = base._sym
    m = 5 if quick else 20
    st0, ref0 = pairs[0]
    t_evalf = time_calls(lambda: sym.evalf(st0.x, st0.y, st0.theta, 0.1, 0.2, ref0), repeat=m)
    rows = [
        {"what": "ours: evaluate + law + extension", "median_us": 1e3 * median(t_ours), "p95_us": 1e3 * p95(t_ours)},
        {"what": "sympy lambdify: same step", "median_us": 1e3 * median(t_base), "p95_us": 1e3 * p95(t_base)},
        {"what": "ours: interpolator evaluate only", "median_us": 1e3 * median(t_interp)},
        {"what": "ours: control law only", "median_us": 1e3 * median(t_law)},
        {"what": "sympy subs/evalf: law only", "median_us": 1e3 * median(t_evalf)},
    ]
    return BenchResult(
        name="tracker",
        median_ms=median(t_ours),
        baseline_median_ms=median(t_base),
        rows=rows,
        baseline="SymPy-lambdified law, same interpolator and bookkeeping",
        extra={"steps_per_replay": n, "goal_us": 50.0, "max_command_difference": diff,
               "meets_goal": 1e3 * median(t_ours) <= 50.0},
    )
