"""Wheel maps (v, ω) ↔ (v_l, v_r): thesis formula, round trip, curvature-keeping saturation."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hiercon_mj.drivers import WheelSpeeds
from hiercon_mj.tracking import unicycle_from_rims, unicycle_from_wheels, wheels_from_unicycle

L, VMAX = 0.041, 0.6


def test_thesis_formula():
    ws = wheels_from_unicycle(0.1, 2.0, wheel_base=L, speed_max=VMAX)
    assert ws.right == pytest.approx(0.1 + 2.0 * L / 2) and ws.left == pytest.approx(0.1 - 2.0 * L / 2)
    assert isinstance(ws, WheelSpeeds)


@given(left=st.floats(-VMAX, VMAX), right=st.floats(-VMAX, VMAX))
def test_round_trip_inside_the_limits(left, right):
    v, w = unicycle_from_wheels(WheelSpeeds(left, right), wheel_base=L)
    ws = wheels_from_unicycle(v, w, wheel_base=L, speed_max=VMAX)
    assert ws.left == pytest.approx(left, abs=1e-12) and ws.right == pytest.approx(right, abs=1e-12)


@given(v=st.floats(-3.0, 3.0), w=st.floats(-200.0, 200.0))
def test_saturation_keeps_the_curvature(v, w):
    ws = wheels_from_unicycle(v, w, wheel_base=L, speed_max=VMAX)
    assert max(abs(ws.left), abs(ws.right)) <= VMAX * (1 + 1e-12)
    v2, w2 = unicycle_from_wheels(ws, wheel_base=L)
    # same curvature (cross-multiplied, valid for v = 0 too) and same sense of motion
    assert v2 * w == pytest.approx(w2 * v, abs=1e-9)
    assert v2 * v >= 0 and w2 * w >= 0
    unsat_peak = max(abs(v - w * L / 2), abs(v + w * L / 2))
    if unsat_peak > VMAX:
        assert max(abs(ws.left), abs(ws.right)) == pytest.approx(VMAX)
        k = VMAX / unsat_peak
        assert v2 == pytest.approx(k * v, abs=1e-12) and w2 == pytest.approx(k * w, abs=1e-9)


def test_bad_input():
    with pytest.raises(ValueError, match="`wheel_base`"):
        wheels_from_unicycle(0.1, 0.0, wheel_base=0.0, speed_max=VMAX)
    with pytest.raises(ValueError, match="finite"):
        wheels_from_unicycle(math.nan, 0.0, wheel_base=L, speed_max=VMAX)
    with pytest.raises(ValueError, match="`speed_max`"):
        wheels_from_unicycle(0.1, 0.0, wheel_base=L, speed_max=-1.0)


def test_numpy_scalar_parameters_give_plain_floats():
    import numpy as np

    ws = wheels_from_unicycle(np.float32(0.1), 2.0, wheel_base=np.float32(L), speed_max=np.int64(1))
    assert type(ws.left) is float and type(ws.right) is float
    assert ws.right == pytest.approx(0.1 + 2.0 * L / 2, rel=1e-6)


@given(left=st.floats(-VMAX, VMAX), right=st.floats(-VMAX, VMAX))
def test_unicycle_from_rims_is_unicycle_from_wheels(left, right):
    assert unicycle_from_rims(left, right, wheel_base=L) == unicycle_from_wheels(WheelSpeeds(left, right), wheel_base=L)


def test_unicycle_from_rims_rejects_what_unicycle_from_wheels_rejects():
    with pytest.raises(ValueError, match="finite"):
        unicycle_from_rims(math.nan, 0.0, wheel_base=L)
    for base in (0.0, -L, math.inf, math.nan, 0):
        with pytest.raises(ValueError, match="wheel_base"):
            unicycle_from_rims(0.1, 0.1, wheel_base=base)
