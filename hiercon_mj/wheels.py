"""Neutral wheel types: :class:`WheelSpeeds` and the Elisa-3 radio's speed byte (one codec for all).

Tracking produces wheel speeds, drivers consume them, the simulator quantizes them as the radio would;
all three import this module, which imports nothing else from the package.

The speed byte (GCtronic's ``elisa3_remote_library``, ``speed()``; firmware and ROS node: 5 mm/s per count)
is sign-magnitude: bit 7 set = forward, bits 0..6 = magnitude in counts of :data:`SPEED_UNIT`. For a signed
count ``c`` the library sends ``c | 0x80`` when ``c >= 0`` and ``(-c) & 0x7F`` otherwise, so zero is
``0x80``. A speed ``v`` [m/s] becomes ``c = sign(v) · min(127, round_half_away(|v| / SPEED_UNIT))``.

Scalar functions (:func:`speed_counts`, :func:`encode_speed`, :func:`decode_speed`, :func:`quantize_speed`)
serve the radio and the MuJoCo driver's per-tick path; :func:`speed_units` and :func:`quantize_speeds` are
the same arithmetic over arrays (tested equal element by element).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = [
    "SPEED_MAX_COUNT",
    "SPEED_UNIT",
    "WheelSpeeds",
    "decode_speed",
    "encode_speed",
    "quantize_speed",
    "quantize_speeds",
    "speed_counts",
    "speed_units",
]

#: Speed byte unit [m/s per count] (5 mm/s).
SPEED_UNIT = 0.005
#: Largest magnitude of the 7-bit count (127 counts = 0.635 m/s at 5 mm/s).
SPEED_MAX_COUNT = 127


@dataclasses.dataclass(frozen=True)
class WheelSpeeds:
    """Wheel rim speeds of one robot, m/s (positive = forward)."""

    left: float
    right: float


def speed_counts(speed: float, *, unit: float = SPEED_UNIT) -> int:
    """Signed count for a rim speed [m/s]: magnitude rounded half away from zero, saturated at 127.

    Raises:
        ValueError: a non-finite speed, or a non-positive ``unit``.
    """
    if not math.isfinite(speed):
        raise ValueError(f"`speed` must be finite, got {speed!r}")
    if not unit > 0:
        raise ValueError(f"`unit` must be positive, got {unit!r}")
    magnitude = min(SPEED_MAX_COUNT, math.floor(abs(speed) / unit + 0.5))
    return -magnitude if speed < 0 else magnitude


def encode_speed(speed: float, *, unit: float = SPEED_UNIT) -> int:
    """The speed byte (0..255) for a rim speed [m/s]: bit 7 = forward, 7-bit magnitude; zero is ``0x80``."""
    c = speed_counts(speed, unit=unit)
    return (c | 0x80) if c >= 0 else ((-c) & 0x7F)


def decode_speed(byte: int, *, unit: float = SPEED_UNIT) -> float:
    """Rim speed [m/s] of a speed byte (inverse of :func:`encode_speed` on its range).

    Raises:
        ValueError: ``byte`` is not an integer in 0..255.
    """
    if not (isinstance(byte, int | np.integer) and 0 <= byte <= 0xFF):
        raise ValueError(f"speed byte must be an integer in 0..255, got {byte!r}")
    magnitude = int(byte) & 0x7F
    return (magnitude if byte & 0x80 else -magnitude) * unit


def quantize_speed(speed: float) -> float:
    """The rim speed [m/s] a robot receives for a requested ``speed`` [m/s]: 5 mm/s steps, ±0.635 m/s.

    Equal to ``decode_speed(encode_speed(speed))`` (zero is ``+0.0``); the scalar hot path of the MuJoCo
    driver. Raises ``ValueError`` for a non-finite speed.
    """
    # speed_counts' arithmetic, inlined for the MuJoCo driver's per-tick path (2.5x faster than calling
    # it); tests check it against the decimal formula and against speed_counts for every count
    if not math.isfinite(speed):
        raise ValueError(f"`speed` must be finite, got {speed!r}")
    units = min(math.floor(abs(speed) / SPEED_UNIT + 0.5), SPEED_MAX_COUNT)
    return math.copysign(units * SPEED_UNIT, speed) if units else 0.0


def speed_units(v: float | np.ndarray) -> np.ndarray:
    """Signed counts of rim speeds ``v`` [m/s], any shape (int64 array of that shape).

    Raises:
        ValueError: any element is NaN or ±inf.
    """
    a = np.asarray(v, dtype=float)
    if not np.isfinite(a).all():
        raise ValueError(f"wheel speed must be finite, got {v!r}")
    mag = np.minimum(np.floor(np.abs(a) / SPEED_UNIT + 0.5), SPEED_MAX_COUNT)
    return (np.sign(a) * mag).astype(np.int64)


def quantize_speeds(v: float | np.ndarray) -> np.ndarray:
    """:func:`quantize_speed` over an array of rim speeds [m/s] (same shape, float64)."""
    return speed_units(v) * SPEED_UNIT
