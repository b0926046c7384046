"""Resampling a recorded run on a frame clock (closed-form synthetic runs as the oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter, read_run
from hiercon_mj.viz.synthetic import synthetic_path, write_synthetic_run
from hiercon_mj.viz.timeline import interpolate_poses, load_timeline

WS = grid_workspace(2, 3, labels={"c11": "a", "c23": "b"})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("viz") / "run", duration=2.0)


def test_frames_follow_the_closed_form_path(run_dir):
    tl = load_timeline(run_dir, fps=7.0)  # frame times fall between the 10 ms log samples
    assert tl.source == "true" and tl.robots == ("elisa1", "elisa2")
    assert len(tl.times) == int(2.0 * 7) + 1
    np.testing.assert_allclose(np.diff(tl.times), 1 / 7.0)
    routes = {"elisa1": ["c11", "c12"], "elisa2": ["c12", "c13"]}
    for r, cells in routes.items():
        exact = np.array([synthetic_path(WS, cells, t, duration=2.0) for t in tl.times])
        # constant-speed straight line: linear interpolation of the samples is exact up to rounding
        np.testing.assert_allclose(tl.tracks[r].poses, exact, atol=1e-9)


def test_references_mpc_and_plans_come_from_the_log(run_dir):
    tl = load_timeline(run_dir, fps=10.0)
    tr = tl.tracks["elisa1"]
    exact = np.array([synthetic_path(WS, ["c11", "c12"], t + 0.1, duration=2.0)[:2] for t in tl.times])
    np.testing.assert_allclose(tr.references, exact, atol=1e-9)
    np.testing.assert_allclose(tr.mpc_t, [0.0, 0.5, 1.0, 1.5, 2.0], atol=1e-12)
    p = tr.mpc_at(0.74)  # the solve at 0.5 s
    np.testing.assert_allclose(p[0], synthetic_path(WS, ["c11", "c12"], 0.5, duration=2.0)[:2], atol=1e-12)
    assert tr.mpc_at(-0.1) is None
    assert tl.plans == [(0.0, {"elisa1": ["c11", "c12", "c12"], "elisa2": ["c12", "c13", "c13"]})]
    assert tl.plan_at(1.0) == tl.plans[0][1]


def test_window_and_source_choice(run_dir):
    tl = load_timeline(run_dir, fps=10.0, source="observed", t_start=0.5, t_end=1.0)
    assert tl.source == "observed"
    np.testing.assert_allclose(tl.times, np.linspace(0.5, 1.0, 6))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"fps": 0}, "fps"), ({"fps": float("nan")}, "fps"), ({"source": "truth"}, "source"),
    ({"t_start": 1.0, "t_end": 0.5}, "empty time window"),
])
def test_bad_arguments_are_named(run_dir, kwargs, match):
    with pytest.raises(ValueError, match=match):
        load_timeline(run_dir, **kwargs)


def test_missing_run_dir_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no run log"):
        load_timeline(tmp_path / "nope")


def _write(tmp_path, messages):
    rd = RunDirectory(tmp_path / "r").create()
    with RunLogWriter(rd.log) as log:
        log.write("/run/info", 0.0, {"robots": ["r1"], "cells": [
            {"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in WS.cells]})
        for topic, t, m in messages:
            log.write(topic, t, m)
    return rd.root


def test_observed_poses_skip_invalid_samples_and_auto_falls_back(tmp_path):
    msgs = []
    for k in range(5):
        valid = k != 2
        x = 0.1 * k if valid else None
        msgs.append(("/robot/r1/pose_observed", 0.1 * k, {"valid": valid, "x": x, "y": 0.0 if valid else None,
                                                           "theta": 0.0 if valid else None}))
    root = _write(tmp_path, msgs)
    tl = load_timeline(read_run(root), fps=10.0)
    assert tl.source == "observed"  # no ground truth in this log
    np.testing.assert_allclose(tl.tracks["r1"].poses[:, 0], [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-12)
    with pytest.raises(ValueError, match="'r1' has no 'true' poses"):
        load_timeline(root, source="true")


def test_heading_interpolates_across_the_pi_cut():
    s = np.array([[0.0, 0, 0, math.pi - 0.1], [1.0, 0, 0, -math.pi + 0.1]])
    th = interpolate_poses(s, np.array([0.5]))[0, 2]
    assert abs(abs(th) - math.pi) < 1e-12  # halfway is ±π, not 0


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-3.1, 3.1)), min_size=1, max_size=20))
def test_interpolation_returns_the_samples_at_sample_times(rows):
    t = np.arange(len(rows), dtype=float)
    s = np.column_stack([t, np.array(rows)])
    out = interpolate_poses(s, t)
    np.testing.assert_allclose(out[:, :2], s[:, 1:3], atol=1e-12)
    d = (out[:, 2] - s[:, 3] + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(d, 0.0, atol=1e-9)


def test_interpolation_rejects_bad_samples():
    with pytest.raises(ValueError, match="non-empty"):
        interpolate_poses(np.zeros((0, 4)), np.zeros(1))
    with pytest.raises(ValueError, match="decrease"):
        interpolate_poses(np.array([[1.0, 0, 0, 0], [0.0, 0, 0, 0]]), np.zeros(1))
