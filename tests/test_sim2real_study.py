"""``hiercon study sim2real`` (hiercon_mj/experiments/sim2real.py): the robots are drawn in the documented
ranges from ``default_rng([S, k])``, coverage is judged per knob kind, and one drawn robot goes through the
whole study (calibration on its own seed, every compensation variant on the next)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from hiercon_mj.experiments.calibrate_noise import KnobFit
from hiercon_mj.experiments.sim2real import RANGES, VARIANTS, _coverage, draw_robot
from hiercon_mj.sim import RobotKnobs


def test_robots_are_drawn_in_the_documented_ranges_from_their_own_generator() -> None:
    rng = np.random.default_rng([7, 3])  # the module docstring's generator, drawn in the same order
    gains, db = rng.uniform(0.55, 1.05, 2), rng.uniform(0.0, 0.02, 2)
    k = draw_robot(7, 3)
    assert k.wheel_gain == pytest.approx(tuple(gains)) and k.deadband == pytest.approx(tuple(db))
    for i in range(20):
        k = draw_robot(1, i)
        assert all(RANGES["wheel_gain"][0] <= g <= RANGES["wheel_gain"][1] for g in k.wheel_gain)
        periods = k.command_latency / 0.01  # whole 10 ms command periods
        assert 0.0 <= k.command_latency <= 0.08 and abs(periods - round(periods)) < 1e-9
        assert 0.0 <= k.pose_dropout <= 0.01 and 0.0 <= k.motor_noise <= 0.05
    assert draw_robot(1, 0) != draw_robot(1, 1) and draw_robot(1, 0) == draw_robot(1, 0)


def test_coverage_per_knob_kind() -> None:
    """A confidence interval covers when lo <= truth <= hi; a deadband interval (L_k, L_k+1] when
    L_k < truth <= L_k+1 (or 0 written and truth <= L_1); a latency when the whole-period value is exact;
    a knob that is not fitted is not counted."""
    truth = RobotKnobs(wheel_gain=(0.9, 1.0), deadband=(0.004, 0.012), command_latency=0.03, pose_noise=0.001)

    class Res:
        knob_fits: ClassVar[dict[str, KnobFit]] = {
            "wheel_gain.left": KnobFit("wheel_gain.left", "fitted", 0.91, "1", (0.89, 0.93), test="t"),
            "wheel_gain.right": KnobFit("wheel_gain.right", "fitted", 0.97, "1", (0.96, 0.99), test="t"),
            "deadband.left": KnobFit("deadband.left", "fitted", 0.0, "m/s", (0.0, 0.005), test="t"),
            "deadband.right": KnobFit("deadband.right", "fitted", 0.0125, "m/s", (0.01, 0.015), test="t"),
            "command_latency": KnobFit("command_latency", "fitted", 0.03, "s", test="t"),
            "pose_noise": KnobFit("pose_noise", "not identifiable", None, "m", reason="r"),
        }

    rows = {r["knob"]: r for r in _coverage("r0", truth, Res())}
    assert rows["wheel_gain.left"]["covered"] is True and rows["wheel_gain.right"]["covered"] is False
    assert rows["deadband.left"]["covered"] is True and rows["deadband.right"]["covered"] is True
    assert rows["command_latency"]["covered"] is True and rows["pose_noise"]["covered"] is None


@pytest.mark.slow
def test_one_held_out_robot_through_the_study(tmp_path: Path) -> None:
    import pandas as pd

    from hiercon_mj.cli import main

    assert main(["study", "sim2real", "--robots", "1", "--seed", "7", "--out", str(tmp_path), "--bootstrap",
                 "30"]) == 0
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    cov = pd.read_parquet(tmp_path / "coverage.parquet")
    assert list(runs.variant) == list(VARIANTS)
    assert runs.P1_margin_m.notna().all() and runs.P3_holds.notna().all()
    assert set(cov.status) <= {"fitted", "not identifiable", "prior"}
    gains = cov[cov.knob.str.startswith("wheel_gain")]
    truth = draw_robot(7, 0)
    assert list(gains.truth) == pytest.approx(list(truth.wheel_gain))  # the truth is the drawn robot's
    report = (tmp_path / "report.md").read_text()
    for variant in VARIANTS:
        assert f"| {variant} | 1 |" in report
    assert (tmp_path / "sim2real.png").stat().st_size > 1000
