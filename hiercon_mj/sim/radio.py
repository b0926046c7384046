"""The Elisa-3 radio's speed byte for the simulator: re-exports of the one codec in :mod:`hiercon_mj.wheels`.

:func:`quantize_speed` here is the array form (:func:`hiercon_mj.wheels.quantize_speeds`), so a simulated
robot receives exactly what a real one would.
"""

from __future__ import annotations

from hiercon_mj.wheels import SPEED_MAX_COUNT, SPEED_UNIT, decode_speed, encode_speed, speed_units
from hiercon_mj.wheels import quantize_speeds as quantize_speed

__all__ = ["SPEED_MAX_COUNT", "SPEED_UNIT", "decode_speed", "encode_speed", "quantize_speed", "speed_units"]
