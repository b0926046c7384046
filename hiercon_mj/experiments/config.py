"""Re-export of the experiment schema, which lives in :mod:`hiercon_mj.experiment` (below the runtime).

Kept for callers of ``hiercon_mj.experiments.config``; new code imports :mod:`hiercon_mj.experiment`.
"""

from hiercon_mj.experiment import Experiment, RunConfig, apply_overrides, experiment_from_dict, load_experiment

__all__ = ["Experiment", "RunConfig", "apply_overrides", "experiment_from_dict", "load_experiment"]
