"""The heading gate (turn in place / reverse before a move from rest) and thesis_ch7 from any heading."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.experiments.config import load_experiment
from hiercon_mj.runtime.runner import run_experiment, with_run_options
from hiercon_mj.tracking.align import HeadingGate, wrap

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"status": lambda line: None}


def test_decide_forward_reverse_and_threshold() -> None:
    g = HeadingGate(0.35, k_omega=6.0, omega_max=6.0, reverse=True)
    d = g.decide(0.0, 0.2)  # 0.2 rad off: go now, forwards
    assert not d.align and not d.reverse and d.error == pytest.approx(0.2)
    d = g.decide(0.0, math.pi - 0.1)  # nearly behind: reverse, 0.1 rad off
    assert not d.align and d.reverse and d.error == pytest.approx(0.1) and d.heading == pytest.approx(-0.1)
    d = g.decide(0.0, math.pi / 2)  # perpendicular: turn 90° either way
    assert d.align and d.error == pytest.approx(math.pi / 2)
    g2 = HeadingGate(0.35, k_omega=6.0, omega_max=6.0, reverse=False)
    d = g2.decide(0.0, math.pi - 0.1)
    assert d.align and not d.reverse and d.error == pytest.approx(math.pi - 0.1)


def test_direction_and_turn_command() -> None:
    g = HeadingGate(0.35, k_omega=6.0, omega_max=2.0, min_travel=0.01)
    pts = np.array([[0.0, 0.0], [0.0, 0.005], [-0.02, 0.02]])  # first point > 1 cm away: 135°
    assert g.direction(pts) == pytest.approx(3 * math.pi / 4)
    assert g.direction(pts[:2]) is None
    g.target = 1.0
    assert g.turn(0.9).omega == pytest.approx(0.6) and g.turn(0.9).v == 0.0
    assert g.turn(-2.0).omega == pytest.approx(2.0)  # saturated
    assert wrap(3 * math.pi) == pytest.approx(math.pi)


def _run(heading: float, driver: str, **tracking):
    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver=driver, laps=1)
    exp = exp.replace(robots=tuple(dataclasses.replace(r, heading=heading) for r in exp.robots),
                      tracking=dataclasses.replace(exp.tracking, **tracking))
    return run_experiment(exp, out_dir=None, figures=False, **QUIET)


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, math.pi, -math.pi / 2])
@pytest.mark.slow
def test_thesis_ch7_keeps_p1_from_any_start_heading_on_the_ideal_plant(heading: float) -> None:
    res = _run(heading, "ideal")
    s = res.summary
    assert s["spec_satisfied"] and s["verdict"] == "completed"
    for k in ("P1", "P2", "P3"):
        assert s["contracts"][k]["holds"], (k, s["contracts"][k]["detail"])
    assert s["contracts"]["P1"]["margin"] >= 0.002  # ≥ 2 mm of δ = 10 mm


@pytest.mark.slow
def test_without_the_gate_a_start_facing_away_breaks_p1_on_mujoco() -> None:
    """The gate is what keeps P1: started at heading π (the first move goes to 225°, 135° off) the robot
    without it breaks P1 in the start transient; with it P1 holds by more than 2 mm."""
    # the thesis's floor (the smooth low-speed inverse keeps this one without the gate: 5.0 mm max deviation)
    off = _run(math.pi, "mujoco", align=False, low_speed="floor").summary["contracts"]["P1"]
    on = _run(math.pi, "mujoco").summary["contracts"]["P1"]
    assert not off["holds"] and on["holds"] and on["margin"] >= 0.002, (off["detail"], on["detail"])


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.slow
def test_team3_keeps_p1_from_random_start_headings_on_the_ideal_plant(seed: int) -> None:
    """A team, every robot started at a heading drawn uniformly in [-π, π): every contract holds, P1 ≥ 2 mm."""
    exp = with_run_options(load_experiment(ROOT / "experiments" / "team3.toml"), driver="ideal", laps=1)
    rng = np.random.default_rng(seed)
    exp = exp.replace(robots=tuple(dataclasses.replace(r, heading=float(rng.uniform(-math.pi, math.pi)))
                                   for r in exp.robots))
    s = run_experiment(exp, out_dir=None, figures=False, **QUIET).summary
    assert s["spec_satisfied"] and s["verdict"] == "completed"
    for k in ("P1", "P2", "P3"):
        assert s["contracts"][k]["holds"], (k, s["contracts"][k]["detail"])
    assert s["contracts"]["P1"]["margin"] >= 0.002, s["contracts"]["P1"]["detail"]
