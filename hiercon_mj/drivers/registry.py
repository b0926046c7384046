"""The driver registry: driver name → constructor. The one place the driver kinds are written.

Config validation (``run.driver``), the CLI's ``--driver`` choices, the sweep's driver check and the lab
emulator's simulated plant all read it. A new driver registers itself once::

    from hiercon_mj.drivers.registry import register_driver

    def make_my_driver(exp, workspace):           # exp: hiercon_mj.experiment.Experiment
        return MyDriver([r.name for r in exp.robots], ...)

    register_driver("mine", make_my_driver, simulated=True, doc="my simulator")

and then ``hiercon run FILE --driver mine`` (after the module that registers it is imported) builds it.
Check a new driver with :func:`hiercon_mj.drivers.check.check_driver`.

The built-in constructors import their driver module only when called, so importing this module loads no
MuJoCo, radio, USB or NatNet code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from hiercon_mj.errors import ConfigError

if TYPE_CHECKING:
    from hiercon_mj.drivers.base import Driver
    from hiercon_mj.experiment import Experiment
    from hiercon_mj.planning.workspace import Workspace

__all__ = ["DriverEntry", "DriverFactory", "driver_entry", "driver_names", "make_driver", "register_driver"]

#: ``(experiment, workspace) -> Driver``: builds the driver for the experiment's robots.
DriverFactory = Callable[["Experiment", "Workspace"], "Driver"]


@dataclasses.dataclass(frozen=True)
class DriverEntry:
    """One registered driver.

    Attributes:
        name: the name used in ``run.driver`` and ``--driver``.
        factory: ``(experiment, workspace) -> Driver``.
        simulated: True for drivers that run without hardware on simulated time (sweeps use only these).
        doc: one line for help texts.
    """

    name: str
    factory: DriverFactory
    simulated: bool
    doc: str


_REGISTRY: dict[str, DriverEntry] = {}


def register_driver(name: str, factory: DriverFactory, *, simulated: bool = True, doc: str = "",
                    replace: bool = False) -> DriverEntry:
    """Register ``factory`` under ``name``.

    Raises:
        ValueError: ``name`` is not a lowercase identifier, or is taken and ``replace`` is False.
        TypeError: ``factory`` is not callable.
    """
    if not (isinstance(name, str) and name.isidentifier() and name == name.lower()):
        raise ValueError(f"driver name must be a lowercase identifier, got {name!r}")
    if not callable(factory):
        raise TypeError(f"driver factory for {name!r} must be callable, got {factory!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"a driver named {name!r} is already registered (pass replace=True to replace it)")
    entry = DriverEntry(name, factory, bool(simulated), doc)
    _REGISTRY[name] = entry
    return entry


def driver_names(*, simulated: bool | None = None) -> tuple[str, ...]:
    """Registered driver names in registration order (``simulated=True``/``False`` filters)."""
    return tuple(n for n, e in _REGISTRY.items() if simulated is None or e.simulated == simulated)


def driver_entry(name: str) -> DriverEntry:
    """The entry of ``name``.

    Raises:
        ConfigError: no driver of that name (the registered names are listed).
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown driver {name!r} (registered: {', '.join(repr(n) for n in _REGISTRY)})") from None


def make_driver(name: str, exp: Experiment, workspace: Workspace) -> Driver:
    """Build driver ``name`` for ``exp``'s robots on ``workspace`` (see :func:`driver_entry` for errors)."""
    return driver_entry(name).factory(exp, workspace)


# -- the built-in drivers ------------------------------------------------------------------------------
def _ideal(exp: Any, workspace: Any) -> Driver:
    """Exact unicycles with the tracking section's wheel base and limit, the sim section's periods."""
    from hiercon_mj.drivers.ideal import IdealDriver

    return IdealDriver(
        [r.name for r in exp.robots],
        wheel_base=exp.tracking.wheel_base,
        wheel_speed_max=exp.tracking.wheel_speed_max,
        observation_period=exp.sim.observation_period,
        command_period=exp.sim.command_period,
        integration_step=exp.sim.timestep,
    )


def _mujoco(exp: Any, workspace: Any) -> Driver:
    """The MuJoCo Elisa-3s with each robot's preset (``robots[].preset``, else ``sim.preset``)."""
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.sim import resolve_preset

    knobs = {r.name: resolve_preset(r.preset) for r in exp.robots if r.preset is not None}
    inner = MujocoDriver(workspace, [r.name for r in exp.robots], sim=exp.sim, knobs=knobs or None)
    return _compensated(inner, exp, exp.sim.compensation, exp.sim.wheel_loop, None, exp.sim.compensation_predict)


def _compensated(inner: Driver, exp: Any, paths: tuple[str, ...], wheel_loop: str,
                 addresses: dict[str, int] | None, predict: bool = False) -> Driver:
    """``inner`` behind the named compensation presets (:mod:`hiercon_mj.drivers.compensation`); closes
    ``inner`` when a preset is refused."""
    from hiercon_mj.drivers.compensation import wrap_with_compensation

    try:
        return wrap_with_compensation(inner, paths, wheel_loop=wheel_loop, speed_max=exp.tracking.wheel_speed_max,
                                      wheel_base=exp.tracking.wheel_base, addresses=addresses,
                                      predict=predict)
    except Exception:
        inner.close()
        raise


def _lab(exp: Any, workspace: Any) -> Driver:
    """The real robots (needs the ``[lab]`` section; ``hiercon lab run --emulate`` without hardware)."""
    from hiercon_mj.drivers.lab import make_lab_driver

    inner = make_lab_driver(exp, workspace)
    lab = exp.lab
    if lab is None or not (lab.compensation or lab.wheel_loop != "off" or lab.compensation_predict):
        return inner
    return _compensated(inner, exp, lab.compensation, lab.wheel_loop, {r.name: r.address for r in lab.robots},
                        lab.compensation_predict)


register_driver("ideal", _ideal, simulated=True, doc="exact unicycle model (closed form)")
register_driver("mujoco", _mujoco, simulated=True, doc="MuJoCo Elisa-3 physics with sim-to-real knobs")
register_driver("lab", _lab, simulated=False, doc="real Elisa-3s: USB radio + motion capture")
