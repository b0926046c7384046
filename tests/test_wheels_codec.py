"""The one Elisa-3 speed-byte codec (:mod:`hiercon_mj.wheels`) against the published formula.

Reference: GCtronic's ``elisa3_remote_library`` ``speed(char value)``: ``value >= 0`` → ``value | 0x80``,
else ``(-value) & 0x7F``, for a signed count ``value``; 5 mm/s per count (firmware, ROS node; see the lab
reference notes). The expected bytes below are computed from that formula and from decimal arithmetic on
the speeds, not from the code under test.
"""

from __future__ import annotations

from decimal import ROUND_HALF_UP, Decimal

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hiercon_mj import wheels
from hiercon_mj.drivers import mujoco, radio
from hiercon_mj.sim import radio as sim_radio


def gctronic_speed(value: int) -> int:
    """The library's ``speed()``, for a signed count in -128..127 (a C ``char``), as an unsigned byte."""
    assert -128 <= value <= 127
    return (value | 0x80) & 0xFF if value >= 0 else (-value) & 0x7F


def counts_of(v: float) -> int:
    """Signed count of ``v`` m/s: |v| / 5 mm/s rounded half away from zero (exact decimal), capped at 127."""
    mag = (Decimal(repr(abs(v))) / Decimal("0.005")).quantize(Decimal(1), rounding=ROUND_HALF_UP)
    mag = min(int(mag), 127)
    return -mag if v < 0 else mag


@pytest.mark.parametrize("count", range(-127, 128))
def test_every_count_encodes_as_the_library_does(count: int) -> None:
    byte = wheels.encode_speed(count * 0.005)
    assert byte == gctronic_speed(count)
    assert wheels.quantize_speed(count * 0.005) == wheels.speed_counts(count * 0.005) * 0.005
    assert wheels.decode_speed(byte) == pytest.approx(count * 0.005, abs=1e-15)


@pytest.mark.parametrize("v", [0.0025, -0.0025, 0.0075, 0.0125, -0.1025, 0.3175, 0.0024, 0.0026])
def test_halves_round_away_from_zero(v: float) -> None:
    assert wheels.speed_counts(v) == counts_of(v)


def test_known_bytes() -> None:
    assert wheels.encode_speed(0.0) == 0x80  # zero is "forward 0", as the library sends it
    assert wheels.encode_speed(-0.0) == 0x80
    assert wheels.encode_speed(0.635) == 0xFF
    assert wheels.encode_speed(-0.635) == 0x7F
    assert wheels.encode_speed(0.1) == 0x80 | 20
    assert wheels.encode_speed(-0.1) == 20
    assert wheels.encode_speed(5.0) == 0xFF and wheels.encode_speed(-5.0) == 0x7F  # saturated at 127
    assert wheels.decode_speed(0x00) == 0.0 and wheels.decode_speed(0x80) == 0.0


@given(st.floats(min_value=-1.0, max_value=1.0, allow_nan=False))
def test_speeds_round_as_decimal_arithmetic_says(v: float) -> None:
    c = counts_of(v)
    assert wheels.speed_counts(v) == c
    assert wheels.encode_speed(v) == gctronic_speed(c)
    assert wheels.quantize_speed(v) == c * 0.005


@given(st.lists(st.floats(min_value=-2.0, max_value=2.0, allow_nan=False), min_size=1, max_size=20))
def test_array_form_equals_scalar_form(vs: list[float]) -> None:
    arr = wheels.quantize_speeds(np.array(vs))
    assert arr.tolist() == [wheels.quantize_speed(v) for v in vs]
    assert wheels.speed_units(vs).tolist() == [wheels.speed_counts(v) for v in vs]


def test_one_codec_everywhere() -> None:
    """The radio, the simulator and the MuJoCo driver use the same functions (no second copy)."""
    assert radio.encode_speed is wheels.encode_speed and radio.decode_speed is wheels.decode_speed
    assert sim_radio.encode_speed is wheels.encode_speed and sim_radio.quantize_speed is wheels.quantize_speeds
    assert mujoco._quantize is wheels.quantize_speed


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_speed_is_an_error(bad: float) -> None:
    with pytest.raises(ValueError, match="finite"):
        wheels.encode_speed(bad)


@pytest.mark.parametrize("bad", [-1, 256, 1.5])
def test_bad_byte_is_an_error(bad: object) -> None:
    with pytest.raises(ValueError, match=r"0\.\.255"):
        wheels.decode_speed(bad)  # type: ignore[arg-type]
