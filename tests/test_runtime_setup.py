"""Start-up checks of the loop: rates, driver choice, re-initialisation projection."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.drivers.ideal import IdealDriver
from hiercon_mj.errors import ConfigError, RateError
from hiercon_mj.experiment import apply_overrides, load_experiment
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.runtime.runner import with_run_options
from hiercon_mj.runtime.setup import loop_rates, make_driver, project_into

ROOT = Path(__file__).resolve().parents[1]
EXP = load_experiment(ROOT / "experiments" / "thesis_ch7.toml")


def test_rates_are_checked_fastest_first() -> None:
    drv = IdealDriver(["elisa1"])
    r = loop_rates(EXP, drv)
    assert (r.tracker_every, r.mpc_every) == (5, 100)  # 0.05 s / 0.01 s, 1 s / 0.01 s
    with pytest.raises(RateError, match=re.escape("`mpc` = 1.0 s is not a whole multiple of `tracker` = 0.03")):
        loop_rates(apply_overrides(EXP, {"tracking.period": 0.03}), drv)
    with pytest.raises(RateError, match="estimator"):
        loop_rates(apply_overrides(EXP, {"run.estimator_period": 0.015}), drv)
    with pytest.raises(RateError, match=re.escape("`tracker` = 0.05 s is not a whole multiple of `command` = 0.02")):
        loop_rates(EXP, IdealDriver(["elisa1"], command_period=0.02, observation_period=0.01))


def test_driver_choice_and_run_options() -> None:
    ws = grid_workspace(4, 5)
    assert isinstance(make_driver(EXP, ws, "ideal"), IdealDriver)
    with pytest.raises(ConfigError, match=r"\[lab\] robots"):  # the real robots need their radio addresses
        make_driver(EXP, ws, "lab")
    with pytest.raises(ConfigError, match="unknown driver"):
        make_driver(EXP, ws, "webots")
    e = with_run_options(EXP, duration=5.0, seed=9)
    assert e.run.duration == 5.0 and e.run.laps is None and e.run.seed == 9
    e = with_run_options(e, laps=2)
    assert e.run.laps == 2 and e.run.duration is None


def test_project_into_a_convex_set() -> None:
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    b = np.array([0.24, -0.01, 0.24, -0.01])  # the box [0.01, 0.24]^2
    c = np.array([0.125, 0.125])
    np.testing.assert_allclose(project_into(np.array([0.1, 0.2]), A, b, c), [0.1, 0.2])
    p = project_into(np.array([0.3, 0.125]), A, b, c)  # along the segment to the centre, onto the face
    np.testing.assert_allclose(p, [0.24, 0.125], atol=1e-8)
    assert np.all(A @ p <= b + 1e-12)
