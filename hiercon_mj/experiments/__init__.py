"""hiercon_mj.experiments: experiment files and the studies built on headless runs.

Modules (import them directly; nothing heavy is imported here):

* :mod:`~hiercon_mj.experiment` — the experiment file (``Experiment``, ``load_experiment``,
  ``apply_overrides``).
* :mod:`~hiercon_mj.experiments.sweep` — ``hiercon sweep``: grid / random search, resumable, local process
  pool or Dask; a package (spec, table, figures, run; :mod:`~hiercon_mj.experiments.points` runs one point).
  ``experiments/ch8_asymmetry.toml`` is the thesis ch. 8 study.
* :mod:`~hiercon_mj.experiments.tune` — ``hiercon tune``: Optuna over a sweep file's keys (worst contract
  margin subject to φ, SQLite study, pruning); ``experiments/tune_thesis_gains.toml`` is a tuning problem.
* :mod:`~hiercon_mj.experiments.wheels` — batched wheel step responses with ``mujoco.rollout``.
* :mod:`~hiercon_mj.experiments.replay` — replaying a recorded run's wheel commands in MuJoCo.
* :mod:`~hiercon_mj.experiments.calibrate` — ``hiercon calibrate``: sim-to-real knobs from a recorded run.
* :mod:`~hiercon_mj.experiments.synthetic` — synthetic recorded runs with known knobs (validation).
* :mod:`~hiercon_mj.experiments.compare` — ``hiercon compare``: a recorded run vs ideal / nominal /
  calibrated simulation.
"""
