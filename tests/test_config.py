"""Strict config loading: unknown keys and wrong types name the dotted key."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiercon_mj.drivers import check_rates, wrap_angle
from hiercon_mj.errors import ConfigError, RateError
from hiercon_mj.experiment import apply_overrides, experiment_from_dict, load_experiment

ROOT = Path(__file__).resolve().parents[1]


def _minimal() -> dict:
    return {"name": "x", "robots": [{"name": "r1", "start": [0.1, 0.1]}]}


def test_every_shipped_experiment_loads() -> None:
    import tomllib

    files = sorted((ROOT / "experiments").glob("*.toml"))
    # Sweep definitions (``[[parameters]]`` over an experiment) have their own loader.
    from hiercon_mj.experiments.sweep import load_sweep

    sweeps = [p for p in files if "parameters" in tomllib.loads(p.read_text())]
    for path in sweeps:
        load_sweep(path)
    files = [p for p in files if p not in sweeps]
    assert len(files) >= 4, "the thesis scenarios are missing"
    for path in files:
        exp = load_experiment(path)
        assert exp.robots


def test_unknown_key_is_named() -> None:
    data = _minimal() | {"mpc": {"horizn": 10}}
    with pytest.raises(ConfigError, match=r"`mpc\.horizn`"):
        experiment_from_dict(data)


def test_wrong_type_is_named() -> None:
    data = _minimal() | {"tracking": {"kp": "fast"}}
    with pytest.raises(ConfigError, match=r"`tracking\.kp` must be a number, got 'fast'"):
        experiment_from_dict(data)


def test_nested_array_type_is_named() -> None:
    data = _minimal()
    data["robots"][0]["start"] = [0.1, "y"]
    with pytest.raises(ConfigError, match=r"`robots\[0\]\.start\[1\]`"):
        experiment_from_dict(data)


def test_post_init_validation_is_config_error() -> None:
    with pytest.raises(ConfigError, match="horizon"):
        experiment_from_dict(_minimal() | {"mpc": {"horizon": 0}})


def test_duplicate_robot_names_rejected() -> None:
    data = _minimal()
    data["robots"].append({"name": "r1", "start": [0.3, 0.3]})
    with pytest.raises(ConfigError, match="'r1'"):
        experiment_from_dict(data)


def test_round_trip_and_overrides() -> None:
    exp = experiment_from_dict(_minimal())
    assert experiment_from_dict(exp.to_dict()) == exp
    assert apply_overrides(exp, {"tracking.kp": 12}).tracking.kp == 12.0
    with pytest.raises(ConfigError, match=r"`tracking\.kq`"):
        apply_overrides(exp, {"tracking.kq": 1.0})


def test_invalid_toml_reports_position(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"line 1"):
        load_experiment(p)


def test_check_rates() -> None:
    assert check_rates(physics=0.001, observation=0.01, command=0.05) == {"observation": 10, "command": 5}
    with pytest.raises(RateError, match=r"`command` = 0.05 s is not a whole multiple of `observation` = 0.02"):
        check_rates(physics=0.001, observation=0.02, command=0.05)
    with pytest.raises(RateError, match="positive"):
        check_rates(physics=0.0)


def test_wrap_angle() -> None:
    import numpy as np

    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    np.testing.assert_allclose(wrap_angle(np.array([7.0, -7.0])), [7.0 - 2 * np.pi, -7.0 + 2 * np.pi])


def test_the_runtime_re_exports_the_run_section() -> None:
    """``hiercon_mj.runtime.config`` re-exports ``[run]``'s schema, which lives below the runtime."""
    from hiercon_mj import experiment
    from hiercon_mj.runtime.config import RunConfig

    assert RunConfig is experiment.RunConfig
