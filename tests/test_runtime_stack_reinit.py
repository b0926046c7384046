"""``RobotStack.reinit`` in isolation: x_m, the piece counter and the reference after a re-initialisation.

One stack with the double-integrator "MPC" of ``tests/test_tracking_restart.py`` (x[k+1] = (p + T v, v + u),
``hiercon_mj/sets/dynamics.py`` line 5) drives x_m along +x at 0.1 m/s for three periods; at t = 3 s x_m is
re-initialised 0.25 m away. The stack's docstring (``hiercon_mj/runtime/stack.py``, "a new piece of the
mid-level signal starts, and the reference restarts there") promises: x_m = (xy, 0), a new piece, and a
reference that holds xy at rest until the next prediction, which then starts at xy — never the stale
prediction (0.15 m along +x at t = 3) nor a handover from it. Both reference modes.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_tracking_restart import N, T, _DoubleIntegrator

from hiercon_mj.runtime.stack import RobotStack
from hiercon_mj.tracking import TrackingConfig, UnicycleState
from hiercon_mj.tracking.base import make_tracker

XY = np.array([0.05, 0.2])  # where x_m is re-initialised [m]


def _stack(mode: str) -> RobotStack:
    cfg = TrackingConfig(mode=mode, align=False)  # type: ignore[arg-type]
    tracker = make_tracker(cfg)
    tracker.reset(UnicycleState(0.0, 0.0, 0.0, 0.0, 0.0))
    s = RobotStack("r", 0, mpc=_DoubleIntegrator((0.1, 0.0)), tracker=tracker, tracking=cfg, period=T,
                   horizon=N, lookahead=1, mid=np.zeros(4), command=("a", "b"))
    for k in range(3):  # three periods of the move from rest: x_m reaches (0.15, 0) at 0.1 m/s by t = 3
        s.advance_model(k * T)
        assert s.solve(k * T).result.success
    s.advance_model(3 * T)
    return s


@pytest.mark.parametrize("mode", ["thesis", "hardware"])
def test_reinit_restarts_the_reference_at_the_new_state(mode: str) -> None:
    s = _stack(mode)
    # before: x_m followed the model (u = 0.05 per step: v = 0.05, 0.1, 0.1 -> p = 0 + 0 + 0.05 + 0.1 = 0.15)
    np.testing.assert_allclose(s.mid, [0.15, 0.0, 0.1, 0.0], atol=1e-12)
    stale = np.array(s.reference.evaluate(3 * T).p)
    assert np.max(np.abs(stale - XY)) > 0.1
    s.reinit(3 * T, XY)
    np.testing.assert_allclose(s.mid, [*XY, 0.0, 0.0], atol=0)
    assert s.piece == 1 and s.last is None
    for t in (3.0, 3.4, 3.99):  # held at rest at XY until the next prediction
        ref = s.reference.evaluate(t)
        np.testing.assert_allclose(ref.p, XY, atol=1e-12)
        np.testing.assert_allclose(ref.dp, [0.0, 0.0], atol=1e-12)
    # the next prediction starts at XY: the reference at t = 3 is XY (no handover from the stale curve)
    assert s.solve(3 * T).result.success
    if mode == "thesis":
        np.testing.assert_allclose(s.reference.evaluate(3 * T).p, XY, atol=1e-12)
    # the model continues from the new state: one step at rest, then u = 0.05 along +x
    s.advance_model(4 * T)
    np.testing.assert_allclose(s.mid, [*XY, 0.05, 0.0], atol=1e-12)


def test_reinit_with_a_whole_state_keeps_its_velocity() -> None:
    s = _stack("thesis")
    x = np.array([0.05, 0.2, 0.0, -0.03])
    s.reinit(3 * T, x)
    np.testing.assert_allclose(s.mid, x, atol=0)
    x[0] = 9.0  # a copy: the caller's array is not x_m
    assert s.mid[0] == pytest.approx(0.05)
    np.testing.assert_allclose(s.reference.evaluate(3.5).p, [0.05, 0.2], atol=1e-12)
