"""``hiercon bench rollout``: a wheel speed-step sweep, ``mujoco.rollout`` vs a Python ``mj_step`` loop.

Ours = :meth:`hiercon_mj.experiments.wheels.WheelStepSweep.rollout` (every point's open-loop controls in
one call, one MjModel per point since the servo gain varies, 1 and 2 threads); baseline = the same
points and controls stepped one ``mj_step`` at a time from Python (:meth:`WheelStepSweep.loop`), same
process, same states bit for bit (tested in tests/test_sweep_wheels.py). Rows: ``threads``, ``ms``,
``ratio`` (loop time / rollout time).
"""

from __future__ import annotations

from hiercon_mj.bench import BenchResult, median, time_calls
from hiercon_mj.experiments.wheels import WheelStepSweep, default_points


def run(*, quick: bool = False) -> BenchResult:
    """``quick``: 8 points × 50 steps once; else 75 points × 200 steps (0.2 s), median of 5."""
    n, duration, repeat = (8, 0.05, 1) if quick else (75, 0.2, 5)
    sweep = WheelStepSweep()
    pts = default_points(n)
    try:
        loop = median(time_calls(lambda: sweep.loop(pts, duration=duration), repeat=repeat))
        rows = [{"threads": 0, "ms": loop, "ratio": 1.0, "what": "python mj_step loop"}]
        best = loop
        for threads in (1, 2):
            ms = median(time_calls(lambda t=threads: sweep.rollout(pts, duration=duration, nthread=t),
                                   repeat=repeat))
            rows.append({"threads": threads, "ms": ms, "ratio": loop / ms, "what": "mujoco.rollout"})
            best = min(best, ms)
    finally:
        sweep.close()
    return BenchResult(name="rollout", median_ms=best, baseline_median_ms=loop, rows=rows,
                       extra={"points": n, "steps": int(round(duration / 0.001))},
                       baseline="Python loop of mj_step per point and step")
