"""The driver registry: one list of driver kinds for config validation, the CLI, sweeps and the lab emulator."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from hiercon_mj.config import ConfigError
from hiercon_mj.drivers import registry
from hiercon_mj.drivers.ideal import IdealDriver
from hiercon_mj.experiment import experiment_from_dict, load_experiment
from hiercon_mj.planning.workspace import grid_workspace

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def test_builtin_drivers() -> None:
    assert registry.driver_names() == ("ideal", "mujoco", "lab")
    assert registry.driver_names(simulated=True) == ("ideal", "mujoco")
    assert registry.driver_names(simulated=False) == ("lab",)


def test_unknown_driver_names_the_registered_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown driver 'webots' \(registered: 'ideal', 'mujoco', 'lab'\)"):
        registry.make_driver("webots", None, None)  # type: ignore[arg-type]
    data = load_experiment(EXPERIMENTS / "thesis_ch7.toml").to_dict()
    data["run"]["driver"] = "webots"
    with pytest.raises(ConfigError, match=r"`driver` must be one of \['ideal', 'mujoco', 'lab'\], got 'webots'"):
        experiment_from_dict(data)


def test_a_registered_driver_is_valid_everywhere(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    built = []

    def factory(exp, workspace):
        built.append(exp.name)
        return IdealDriver([r.name for r in exp.robots], wheel_base=exp.tracking.wheel_base)

    registry.register_driver("toy", factory, simulated=True, doc="a test driver")
    exp = load_experiment(EXPERIMENTS / "thesis_ch7.toml")
    data = exp.to_dict()
    data["run"]["driver"] = "toy"
    exp = experiment_from_dict(data)  # config validation accepts it
    drv = registry.make_driver("toy", exp, grid_workspace(4, 5))
    assert isinstance(drv, IdealDriver) and built == ["thesis_ch7"]
    # the CLI's choices come from the registry
    from hiercon_mj.commands import demo, run

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    run.register(sub)
    demo.register(sub)
    assert parser.parse_args(["run", "x.toml", "--driver", "toy"]).driver == "toy"
    assert parser.parse_args(["demo", "--driver", "toy"]).driver == "toy"
    with pytest.raises(SystemExit):
        parser.parse_args(["demo", "--driver", "lab"])  # demo: simulated drivers only
    # the sweep's driver check too
    from hiercon_mj.experiments.sweep import Parameter, SweepDefinition

    def sweep(driver: str) -> SweepDefinition:
        return SweepDefinition(name="s", base=EXPERIMENTS / "thesis_ch7.toml", driver=driver,
                               parameters=(Parameter("tracking.kp", values=(1.0, 2.0)),))

    assert sweep("toy").driver == "toy"
    with pytest.raises(ConfigError, match=r"sweep `driver` must be one of \['ideal', 'mujoco', 'toy'\], got 'lab'"):
        sweep("lab")
    with pytest.raises(ValueError, match="already registered"):
        registry.register_driver("toy", factory)


@pytest.mark.parametrize(("name", "err"), [("Bad Name", ValueError), ("ok", TypeError)])
def test_bad_registrations(name: str, err: type[Exception], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    with pytest.raises(err):
        registry.register_driver(name, 42 if err is TypeError else (lambda e, w: None))  # type: ignore[arg-type]
