"""Exception types shared by every layer.

Errors raised at user-facing boundaries name the offending thing and its value. Solver and planner
*failures* are not exceptions: they are result objects (``success=False`` plus a reason).
"""

from __future__ import annotations


class HierconError(Exception):
    """Base class of every error raised by hiercon_mj."""


class ConfigError(HierconError, ValueError):
    """An experiment file or config object is malformed (unknown key, wrong type, bad value)."""


class ArgumentError(ConfigError, TypeError):
    """A bad argument to a notebook API function (:mod:`hiercon_mj.api`): an unknown keyword, a wrong type or
    a bad value; the message names the argument and the value. A :class:`ConfigError`, and a ``TypeError``
    too (what Python raises for an unknown keyword)."""


class SpecError(HierconError, ValueError):
    """An LTL formula could not be parsed or used (syntax error, unknown proposition, ...)."""


class WorkspaceError(HierconError, ValueError):
    """A workspace partition is invalid (overlapping cells, gaps, unknown labels, ...)."""


class PlanningError(HierconError):
    """No accepting run exists for the request; the message says why."""


class NoPlanError(PlanningError):
    """A valid planning request has no accepting run from the given cells and automaton states (as opposed
    to a request the planner refuses: a bad start, an engine that cannot take the formula)."""


class RateError(HierconError, ValueError):
    """Loop periods are not whole multiples of each other."""


class DriverError(HierconError, RuntimeError):
    """A driver could not perform a request (device missing, robot not answering, ...)."""
