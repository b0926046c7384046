"""The Elisa-3 radio's speed byte, vectorized for the simulator.

The byte itself (sign-magnitude, bit 7 = forward, 0..127 units of 5 mm/s) is defined once, in
:mod:`hiercon_mj.drivers.radio` (:func:`~hiercon_mj.drivers.radio.encode_speed`,
:func:`~hiercon_mj.drivers.radio.decode_speed`), which the lab driver sends. :func:`quantize_speed` is
``decode_speed(encode_speed(v))`` over arrays, so a simulated robot receives exactly what a real one would.
"""

from __future__ import annotations

import numpy as np

from hiercon_mj.drivers.radio import SPEED_MAX_COUNT, SPEED_UNIT, decode_speed, encode_speed

__all__ = ["SPEED_MAX_COUNT", "SPEED_UNIT", "decode_speed", "encode_speed", "quantize_speed", "speed_units"]


def speed_units(v: float | np.ndarray) -> np.ndarray:
    """Signed speed in byte units: ``round(|v| / 5 mm/s)`` (halves away from zero) clipped to 127, signed.

    ``v`` [m/s], any shape; returns an int64 array of that shape. Raises ``ValueError`` for NaN or ±inf.
    """
    a = np.asarray(v, dtype=float)
    if not np.isfinite(a).all():
        raise ValueError(f"wheel speed must be finite, got {v!r}")
    mag = np.minimum(np.floor(np.abs(a) / SPEED_UNIT + 0.5), SPEED_MAX_COUNT)
    return (np.sign(a) * mag).astype(np.int64)


def quantize_speed(v: float | np.ndarray) -> np.ndarray:
    """The speed [m/s] the robot receives for a requested ``v`` [m/s] (any shape): 5 mm/s steps, ±0.635."""
    return speed_units(v) * SPEED_UNIT
