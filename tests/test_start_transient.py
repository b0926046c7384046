"""The thesis-mode start transient on an impaired robot (issue 19, item 4): a start from rest with a noisy pose
and command latency, and the latency-aware observations' reference lead.

Mechanism (measured, docs: sim-to-real.md, "The start transient, found and fixed"): with the thesis's seed
v = v_min the tracker
creeps off before the reference moves, brakes back through v = 0, and each zero crossing inside the floor flips
sign(v_eff), so ω_d = n·r / v_eff (n·r = Kp × a millimetre of pose-estimate error) reverses: the worn robot
spun to 130° and back in the first second and broke P1. The fix: the C¹ inverse v³ / (v⁴ + v_min⁴) and a
start from rest at v = 0 (``tracking.low_speed = "smooth"``). Under the latency-aware driver the pose is predicted to
now + command latency and the reference must be evaluated there, or the robot lags it by v × latency.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.drivers.compensation import CompensatedDriver, WheelMap, save_wheel_map
from hiercon_mj.drivers.ideal import IdealDriver
from hiercon_mj.tracking import FeedbackLinearizationTracker, TrackingConfig, UnicycleState
from hiercon_mj.tracking.interpolator import Reference


def _rest_ref() -> Reference:
    return Reference(0.0, (0.0, 0.001), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))  # 1 mm to the left, at rest


def _g(v: float, vmin: float) -> float:
    return v**3 / (v**4 + vmin**4)


@pytest.mark.parametrize("direction", [1, -1])
def test_start_from_rest_does_not_creep_and_turns_nothing_at_rest(direction: int) -> None:
    cfg = TrackingConfig()
    tr = FeedbackLinearizationTracker(cfg)
    tr.reset(UnicycleState(0.0, 0.0, 0.0, direction * cfg.v_min, 0.0))  # the gate's forward / reverse start
    assert tr.velocity[0] == 0.0 and tr.direction == direction  # at rest, not creeping at v_min
    cmd = tr.step(UnicycleState(0.0, 0.0, 0.0), _rest_ref(), 0.0)
    # a lateral error at rest: a unicycle cannot correct it without moving, so nothing turns
    assert tr.last.omega_d == 0.0 and cmd.omega == 0.0 and cmd.v == 0.0


def test_smooth_inverse_closed_form_and_continuity_through_zero() -> None:
    cfg = TrackingConfig()
    tr = FeedbackLinearizationTracker(cfg)
    vm = cfg.v_min
    nr = cfg.kp * 0.001  # n·r of a 1 mm lateral error, at rest
    s = UnicycleState(0.0, 0.0, 0.0)
    for v in (-4 * vm, -vm, -0.3 * vm, 0.0, 0.3 * vm, vm, 2 * vm, 4 * vm, 10 * vm):
        wd = tr.law(0.0, 0.0, 0.0, v, 0.0, _rest_ref())[2]
        assert wd == pytest.approx(nr * _g(v, vm), rel=1e-12, abs=1e-15)
    assert _g(2 * vm, vm) * 2 * vm == pytest.approx(16 / 17)  # 0.94 / v at 2 v_min
    assert _g(4 * vm, vm) * 4 * vm == pytest.approx(256 / 257)  # 0.996 / v at 4 v_min
    # ω_d is continuous through v = 0 (a reversal), where the thesis's floor jumps by 2 n·r / v_min
    eps = 1e-5
    smooth = [tr.law(0.0, 0.0, 0.0, v, 0.0, _rest_ref())[2] for v in (-eps, eps)]
    assert abs(smooth[1] - smooth[0]) < 1e-6
    floor = FeedbackLinearizationTracker(TrackingConfig(low_speed="floor"))
    jump = [floor.law(0.0, 0.0, 0.0, v, 0.0, _rest_ref())[2] for v in (-eps, eps)]
    assert jump[1] - jump[0] == pytest.approx(2 * nr / vm)
    del s


def test_thesis_floor_is_kept_behind_the_option() -> None:
    cfg = TrackingConfig(low_speed="floor")
    tr = FeedbackLinearizationTracker(cfg)
    tr.reset(UnicycleState(0.0, 0.0, 0.0, 0.0, 0.0))
    assert tr.velocity[0] == cfg.v_min
    tr.step(UnicycleState(0.0, 0.0, 0.0), _rest_ref(), 0.0)
    assert tr.last.omega_d == pytest.approx(cfg.kp * 0.001 / cfg.v_min)  # 1 mm → 1.7 rad/s at rest
    with pytest.raises(ValueError, match="low_speed"):
        TrackingConfig(low_speed="nope")  # type: ignore[arg-type]


def test_reference_lead_is_the_latency_only_when_predicting() -> None:
    m = WheelMap("r", (1.0, 1.0), command_latency=0.04, pose_latency=0.01, excitation_s=20.0)
    on = CompensatedDriver(IdealDriver(["r"]), {"r": m}, speed_max=0.6, wheel_base=0.041, predict=True)
    off = CompensatedDriver(IdealDriver(["r"]), {"r": m}, speed_max=0.6, wheel_base=0.041, predict=False)
    assert on.reference_lead("r") == pytest.approx(0.04)
    assert off.reference_lead("r") == 0.0
    assert on.reference_lead("unmapped") == 0.0


def _worn_run(tmp_path: Path, seed: int, **overrides: object) -> dict:
    """lab_case1 in thesis mode on the MuJoCo `worn` robot, latency-aware compensation with its true map."""
    from hiercon_mj.experiments.config import apply_overrides, load_experiment
    from hiercon_mj.resources import scenario_path
    from hiercon_mj.runtime.runner import run_experiment
    from hiercon_mj.sim import preset

    k = preset("worn")
    g = tuple(float(a * b) for a, b in zip(k.wheel_gain, k.radius_scale, strict=True))
    path = save_wheel_map(WheelMap("elisa1", g, deadband=k.deadband, command_latency=k.command_latency,
                                   pose_latency=k.pose_latency, excitation_s=20.0), tmp_path / "comp.toml")
    exp = apply_overrides(load_experiment(scenario_path("lab_case1")), {
        "tracking.mode": "thesis", "sim.preset": "worn", "sim.compensation": [str(path)],
        "sim.compensation_predict": True, "run.laps": 1, "run.seed": seed, "run.driver": "mujoco",
        "run.max_time": 60.0, **overrides})
    return run_experiment(exp, out_dir=None).summary


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_worn_robot_with_compensation_keeps_p1(tmp_path: Path, seed: int) -> None:
    """Measured: +5.4 / +5.0 mm (seeds 0, 1); with the thesis's floor and no lead −14.2 / −6.3 mm."""
    s = _worn_run(tmp_path, seed)
    assert s["spec_satisfied"]
    assert s["contracts"]["P1"]["holds"], s["contracts"]["P1"]["detail"]
    assert s["contracts"]["P1"]["margin"] > 0.5e-3


@pytest.mark.slow
def test_the_old_start_breaks_p1_on_the_worn_robot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The planted old behaviour fails where the fix holds: the thesis's floor, the tracker started at the
    start of the first period rather than where the reference is at rest, and no reference lead (seed 0:
    first violation at t ≈ 1.3 s, the start transient). Without the lead alone the latency lag v·τ breaks
    P1 later in the lap (t ≈ 5 s): the lead is needed, and either start fix keeps the start."""
    from hiercon_mj.drivers.compensation import CompensatedDriver

    monkeypatch.setattr(CompensatedDriver, "reference_lead", lambda self, name: 0.0)
    s = _worn_run(tmp_path, 0, **{"tracking.low_speed": "floor", "tracking.align_start": False,
                                  "run.start_assumption": False})
    p1 = s["contracts"]["P1"]
    assert not p1["holds"] and p1["first_violation_s"] < 1.5
    assert math.isfinite(p1["margin"]) and np.isfinite(p1["max_deviation"])
    (tmp_path / "lag").mkdir()
    lag = _worn_run(tmp_path / "lag", 0)["contracts"]["P1"]
    assert not lag["holds"] and lag["first_violation_s"] > 1.5
