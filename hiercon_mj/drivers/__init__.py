"""Drivers: one interface (:class:`Driver`), three faces (MuJoCo, ideal unicycle, Elisa-3 lab).

:mod:`~hiercon_mj.drivers.registry` names them (``register_driver``, ``make_driver``, ``driver_names``);
:func:`hiercon_mj.drivers.check.check_driver` checks a driver against the interface; the lab section's
config is :mod:`~hiercon_mj.drivers.lab_config` (plain dataclasses, no hardware code).
"""

from hiercon_mj.drivers.base import (
    Driver,
    Observation,
    RobotObservation,
    WheelSpeeds,
    check_rates,
    wrap_angle,
)

__all__ = ["Driver", "Observation", "RobotObservation", "WheelSpeeds", "check_rates", "wrap_angle"]
