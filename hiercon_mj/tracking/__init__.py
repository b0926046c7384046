"""Bottom layer: the interpolator T_α,T, the dynamic unicycle, the feedback-linearization tracker, the
hardware go-to-point fallback and the wheel maps (thesis appendices B, C and ch. 8).

Every controller has the :class:`Tracker` interface (``reset(state)``, ``step(state, reference, t)``) and
:func:`make_tracker` picks one by ``TrackingConfig.mode``.
"""

from hiercon_mj.tracking.base import Tracker, make_tracker
from hiercon_mj.tracking.config import TrackingConfig
from hiercon_mj.tracking.feedback import FeedbackLinearizationTracker, LawOutput, lyapunov_matrix
from hiercon_mj.tracking.goto import GoToPointController
from hiercon_mj.tracking.interpolator import (
    ACCEL_CONSTANT,
    DEVIATION_CONSTANT,
    JERK_CONSTANT,
    Reference,
    StreamingInterpolator,
    deviation_bound,
    interpolate,
)
from hiercon_mj.tracking.unicycle import DynamicUnicycle, UnicycleCommand, UnicycleState
from hiercon_mj.tracking.wheels import unicycle_from_rims, unicycle_from_wheels, wheels_from_unicycle

__all__ = [
    "ACCEL_CONSTANT",
    "DEVIATION_CONSTANT",
    "JERK_CONSTANT",
    "DynamicUnicycle",
    "FeedbackLinearizationTracker",
    "GoToPointController",
    "LawOutput",
    "Reference",
    "StreamingInterpolator",
    "Tracker",
    "TrackingConfig",
    "UnicycleCommand",
    "UnicycleState",
    "deviation_bound",
    "interpolate",
    "lyapunov_matrix",
    "make_tracker",
    "unicycle_from_rims",
    "unicycle_from_wheels",
    "wheels_from_unicycle",
]
