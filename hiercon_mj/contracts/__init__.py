"""Run-time contract monitors (thesis sections 5-2-4 and 5-4): P1, P2, P3 and the layers' assumptions.

Pure functions over recorded signals (:mod:`hiercon_mj.contracts.monitors`), written in the thesis's
transducer maps (:mod:`hiercon_mj.contracts.signals`) with exact L∞ margins
(:mod:`hiercon_mj.contracts.geometry`). Each gives a :class:`Verdict`: holds, worst margin, first
violation time, the layer whose guarantee it is; :func:`blame` picks the one that broke first.
"""

from hiercon_mj.contracts.geometry import UnionDepth, union_depth
from hiercon_mj.contracts.monitors import (
    Command,
    P1Result,
    TransitionEpisode,
    Verdict,
    blame,
    check_bound,
    check_p1,
    check_p2,
    check_p3,
    check_transitions,
    combine,
)
from hiercon_mj.contracts.signals import eventify, linear_interpolate, quantize, sample

__all__ = [
    "Command",
    "P1Result",
    "TransitionEpisode",
    "UnionDepth",
    "Verdict",
    "blame",
    "check_bound",
    "check_p1",
    "check_p2",
    "check_p3",
    "check_transitions",
    "combine",
    "eventify",
    "linear_interpolate",
    "quantize",
    "sample",
    "union_depth",
]
