"""The speed byte: the simulator's vectorized quantization is exactly the lab driver's byte round trip."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hiercon_mj.drivers.mujoco import _quantize
from hiercon_mj.drivers.radio import decode_speed, encode_speed
from hiercon_mj.sim.radio import SPEED_UNIT, quantize_speed, speed_units


@given(st.floats(min_value=-2.0, max_value=2.0, allow_nan=False))
def test_quantize_equals_byte_round_trip(v: float) -> None:
    assert float(quantize_speed(v)) == decode_speed(encode_speed(v)) == _quantize(v)  # the driver's scalar path


def test_steps_rounding_and_saturation() -> None:
    np.testing.assert_array_equal(speed_units([0.0, 0.0024, 0.0025, -0.0025, 0.1012, 0.6, 0.635, 1.0, -9.0]),
                                  [0, 0, 1, -1, 20, 120, 127, 127, -127])
    assert float(quantize_speed(1.0)) == pytest.approx(127 * SPEED_UNIT)
    assert quantize_speed(np.zeros((3, 2))).shape == (3, 2)


def test_bad_speed_is_an_error() -> None:
    with pytest.raises(ValueError, match="finite"):
        speed_units([0.1, float("nan")])
