"""Config section ``[run]``: re-export of :class:`hiercon_mj.experiment.RunConfig` (the schema lives below
the runtime, so that the experiment file imports nothing above it)."""

from hiercon_mj.experiment import RunConfig

__all__ = ["RunConfig"]
