r"""Where the bottom layer's reference comes from: the thesis's interpolator, or the hardware look-ahead.

The middle layer hands the bottom layer one prediction per period T: the MPC's states ``x[0..N]`` (``(N+1,
4)``: position [m], velocity [m/s]) starting at ``t0``. What the tracker then follows depends on the mode:

* **thesis** (:class:`InterpolatedReference`): ``T_α,T`` — the C³ streaming interpolator through the
  predicted positions (thesis appendix B), evaluated at the tracker's time; the feedback-linearization
  tracker needs its first three derivatives.
* **hardware** (:class:`LookaheadReference`): the thesis's ch. 8 fallback — the go-to-point P-controller
  drives to the position ``k`` periods ahead in the latest prediction (``k = run.goto_lookahead``, capped at
  N); before the first prediction, the mid-level position itself. Its derivatives are zero: the
  go-to-point controller reads only ``p``.

Both restart on :meth:`ReferenceSource.restart` (a re-initialised mid-level state after a replan): the
reference never sweeps from the old mid-level state to the new one.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from hiercon_mj.tracking.interpolator import Reference, StreamingInterpolator


class ReferenceSource(Protocol):
    """The reference the bottom layer follows, fed by the middle layer's predictions."""

    def push(self, t0: float, states: np.ndarray) -> None:
        """A new prediction ``states (K, 4)`` (positions, velocities) at ``t0 + kT`` [s]."""

    def restart(self, t: float, xy: np.ndarray) -> None:
        """Forget every prediction: the reference holds ``xy (2,)`` [m] at rest from ``t`` until the next push."""

    def evaluate(self, t: float) -> Reference:
        """The reference at ``t`` [s]."""


class InterpolatedReference:
    """Thesis mode: the streaming C³ interpolator ``T_α,T`` through the predicted positions.

    Args:
        period: middle-layer period T [s].
        alpha: blend window as a fraction of T (0 < alpha <= 1).
        start: ``(2,)`` the mid-level position [m] held until the first push.
    """

    def __init__(self, period: float, alpha: float, start: np.ndarray) -> None:
        self.period = float(period)
        self.alpha = float(alpha)
        self._interp = StreamingInterpolator(self.period, self.alpha)
        self._hold: Reference | None = Reference(0.0, (float(start[0]), float(start[1])))
        self.restarts = 0

    @property
    def interpolator(self) -> StreamingInterpolator:
        """The current streaming interpolator (a new one after each restart)."""
        return self._interp

    def push(self, t0: float, states: np.ndarray) -> None:
        self._interp.push(t0, states[:, :2], states[:, 2:])
        self._hold = None

    def restart(self, t: float, xy: np.ndarray) -> None:
        self._interp = StreamingInterpolator(self.period, self.alpha)
        self._hold = Reference(float(t), (float(xy[0]), float(xy[1])))
        self.restarts += 1

    def evaluate(self, t: float) -> Reference:
        hold = self._hold
        if hold is not None:
            return Reference(t, hold.p)
        return self._interp.evaluate(t)


class LookaheadReference:
    """Hardware mode: the predicted position ``lookahead`` periods ahead (zero derivatives).

    Args:
        lookahead: k ≥ 1, capped by the prediction's length.
        start: ``(2,)`` the mid-level position [m] used until the first push.
    """

    def __init__(self, lookahead: int, start: np.ndarray) -> None:
        if lookahead < 1:
            raise ValueError(f"`lookahead` must be at least 1, got {lookahead!r}")
        self.lookahead = int(lookahead)
        self._p = (float(start[0]), float(start[1]))
        self.restarts = 0

    def push(self, t0: float, states: np.ndarray) -> None:
        k = min(self.lookahead, len(states) - 1)
        self._p = (float(states[k, 0]), float(states[k, 1]))

    def restart(self, t: float, xy: np.ndarray) -> None:
        self._p = (float(xy[0]), float(xy[1]))
        self.restarts += 1

    def evaluate(self, t: float) -> Reference:
        return Reference(t, self._p)


def make_reference(mode: str, *, period: float, alpha: float, lookahead: int,
                   start: np.ndarray) -> InterpolatedReference | LookaheadReference:
    """The reference source of a tracking mode (``"thesis"`` or ``"hardware"``).

    Raises:
        ValueError: an unknown mode (named).
    """
    if mode == "thesis":
        return InterpolatedReference(period, alpha, start)
    if mode == "hardware":
        return LookaheadReference(lookahead, start)
    raise ValueError(f"unknown tracking mode {mode!r} (expected 'thesis' or 'hardware')")
