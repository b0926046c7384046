"""The one interface every bottom-layer controller has, and the factory that picks one by config."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from hiercon_mj.errors import ConfigError
from hiercon_mj.tracking.config import TrackingConfig
from hiercon_mj.tracking.interpolator import Reference
from hiercon_mj.tracking.unicycle import UnicycleCommand, UnicycleState


@runtime_checkable
class Tracker(Protocol):
    """A bottom-layer controller: called once per tracker period with the latest state estimate."""

    def reset(self, state: UnicycleState) -> None:
        """Start a new run from ``state`` (called before the first :meth:`step`)."""

    def step(self, state: UnicycleState, reference: Reference, t: float) -> UnicycleCommand:
        """The command to hold from time ``t`` [s] until the next step."""


def make_tracker(config: TrackingConfig | None = None) -> Tracker:
    """``'thesis'`` → :class:`FeedbackLinearizationTracker`, ``'hardware'`` → :class:`GoToPointController`.

    Raises:
        ConfigError: an unknown ``config.mode``.
    """
    from hiercon_mj.tracking.feedback import FeedbackLinearizationTracker
    from hiercon_mj.tracking.goto import GoToPointController

    cfg = config or TrackingConfig()
    if cfg.mode == "thesis":
        return FeedbackLinearizationTracker(cfg)
    if cfg.mode == "hardware":
        return GoToPointController(cfg)
    raise ConfigError(f"`tracking.mode` must be 'thesis' or 'hardware', got {cfg.mode!r}")
