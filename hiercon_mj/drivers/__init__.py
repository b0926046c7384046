"""Drivers: one interface (:class:`Driver`), three faces (MuJoCo, ideal unicycle, Elisa-3 lab).

:mod:`~hiercon_mj.drivers.registry` names them (``register_driver``, ``make_driver``, ``driver_names``);
:func:`hiercon_mj.drivers.check.check_driver` checks a driver against the interface; the lab section's
config is :mod:`~hiercon_mj.drivers.lab_config` (plain dataclasses, no hardware code).

The interface's names (``Driver``, ``Observation``, ...) are re-exported from :mod:`~hiercon_mj.drivers.base`
on first use (PEP 562), so importing the registry or the lab config — what the CLI's parsers and
``hiercon CMD --help`` need — loads no numpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hiercon_mj.drivers.base import (
        Driver,
        Observation,
        RobotObservation,
        WheelSpeeds,
        check_rates,
        wrap_angle,
    )

__all__ = ["Driver", "Observation", "RobotObservation", "WheelSpeeds", "check_rates", "wrap_angle"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from hiercon_mj.drivers import base

        return getattr(base, name)
    raise AttributeError(f"module 'hiercon_mj.drivers' has no attribute {name!r}")
