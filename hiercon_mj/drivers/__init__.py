"""Drivers: one interface (:class:`Driver`), three faces (MuJoCo, ideal unicycle, Elisa-3 lab)."""

from hiercon_mj.drivers.base import (
    Driver,
    Observation,
    RobotObservation,
    WheelSpeeds,
    check_rates,
    wrap_angle,
)

__all__ = ["Driver", "Observation", "RobotObservation", "WheelSpeeds", "check_rates", "wrap_angle"]
