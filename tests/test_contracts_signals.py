"""Transducer maps: linear interpolator, sampler, quantizer, eventifier."""

from __future__ import annotations

import numpy as np

from hiercon_mj.contracts.signals import eventify, eventify_with_index, linear_interpolate, max_dwell, quantize, sample
from hiercon_mj.planning.workspace import grid_workspace


def test_linear_interpolate_passes_through_samples_and_is_undefined_outside() -> None:
    ts = np.array([0.0, 1.0, 2.0])
    xs = np.array([[0.0, 0.0], [1.0, 2.0], [1.0, 0.0]])
    t = np.array([-0.5, 0.0, 0.5, 1.0, 1.25, 2.0, 2.5])
    out = linear_interpolate(ts, xs, t)
    assert np.isnan(out[0]).all() and np.isnan(out[-1]).all()
    np.testing.assert_allclose(out[1:6], [[0, 0], [0.5, 1.0], [1, 2], [1, 1.5], [1, 0]])


def test_sample_picks_the_nearest_sample_within_tolerance() -> None:
    t = np.arange(0.0, 1.0001, 0.01)
    x = np.column_stack([t, 2 * t])
    mask, vals = sample(t, x, np.array([0.0, 0.5, 0.505, 2.0]), tol=1e-6)
    assert mask.tolist() == [True, True, False, False]
    np.testing.assert_allclose(vals[1], [0.5, 1.0])


def test_quantize_and_eventify() -> None:
    ws = grid_workspace(2, 2, cell_size=1.0)
    pts = np.array([[0.5, 0.5], [0.6, 0.5], [1.5, 0.5], [1.5, 1.5], [3.0, 3.0]])
    assert quantize(pts, ws) == ["c11", "c11", "c12", "c22", None]
    assert eventify(["a", "a", "b", "b", "a"]) == ["a", "b", "a"]
    assert eventify_with_index(["a", "a", "b"]) == [(0, "a"), (2, "b")]
    assert max_dwell(["a", "a", "a", "b", "b"]) == 3
