"""The ``[tune]`` section of a sweep file: how ``hiercon tune`` searches the sweep's parameters.

::

    [tune]
    trials = 16                 # trials (parameter points) to finish, pruned ones included
    runs = 48                   # optional budget of runs (trial × seed): a trial starts only if all its seeds fit
    sampler = "tpe"             # "tpe" (default), "random", "cmaes", "gp", "qmc"
    sampler_seed = 0
    startup_trials = 5          # TPE/GP: random trials before the model is used
    pruner = "hopeless"         # "hopeless" (default), "median", "none"
    margins = ["contracts.P1.margin"]   # the objective: the worst of these over the seeds [m]
    require_spec = true         # a trial is feasible only if every seed satisfies the specification
    infeasible_penalty = 1.0    # [m] subtracted from an infeasible trial's worst margin
    fresh_seeds = [100, 101, 102]       # re-run of the best trial (default: 1000 + each seed)

The seeds, fixed overrides, driver and parameters are the sweep file's own, so ``hiercon sweep FILE``
(a random or grid search) and ``hiercon tune FILE`` search the same space on the same seeds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal

from hiercon_mj.config import field
from hiercon_mj.errors import ConfigError

SAMPLERS: tuple[str, ...] = ("tpe", "random", "cmaes", "gp", "qmc")
PRUNERS: tuple[str, ...] = ("hopeless", "median", "none")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """How a study searches (see the module docstring)."""

    trials: int = field(20, unit="count", doc="trials to finish (complete or pruned)")
    runs: int | None = field(None, unit="runs",
                             doc="optional budget of runs (trial × seed): a trial starts only while all "
                             "its seeds fit, so a study never uses more")
    sampler: Literal["tpe", "random", "cmaes", "gp", "qmc"] = field("tpe", doc="Optuna sampler")
    sampler_seed: int = field(0, unit="-", doc="seed of the sampler")
    startup_trials: int = field(5, unit="count", doc="TPE/GP: random trials before the model guides the search")
    pruner: Literal["hopeless", "median", "none"] = field(
        "hopeless", doc="'hopeless': stop a trial once its worst margin so far is below the best finished "
        "trial's (the final value can only be lower); 'median': Optuna's MedianPruner; 'none'")
    margins: tuple[str, ...] = field(("contracts.P1.margin",), doc="margin columns [m]; the objective is "
                                     "their worst over the seeds (P1 first by default)")
    require_spec: bool = field(True, doc="feasible only if every seed satisfies the specification")
    infeasible_penalty: float = field(1.0, unit="m", doc="subtracted from an infeasible trial's worst margin [m]")
    fresh_seeds: tuple[int, ...] | None = field(None, unit="-",
                                                doc="seeds of the best trial's re-run (default 1000 + s)")

    def __post_init__(self) -> None:
        for name in ("trials", "startup_trials"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= (1 if name == "trials" else 0)):
                raise ConfigError(f"tune `{name}` must be an integer >= {1 if name == 'trials' else 0}, got {v!r}")
        if self.runs is not None and not (isinstance(self.runs, int) and not isinstance(self.runs, bool)
                                          and self.runs >= 1):
            raise ConfigError(f"tune `runs` must be an integer >= 1, got {self.runs!r}")
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"tune `sampler` must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.pruner not in PRUNERS:
            raise ConfigError(f"tune `pruner` must be one of {', '.join(PRUNERS)}, got {self.pruner!r}")
        if not (isinstance(self.sampler_seed, int) and not isinstance(self.sampler_seed, bool)):
            raise ConfigError(f"tune `sampler_seed` must be an integer, got {self.sampler_seed!r}")
        if not self.margins or not all(isinstance(m, str) and m for m in self.margins):
            raise ConfigError(f"tune `margins` must be a non-empty list of table columns, got {self.margins!r}")
        if not isinstance(self.require_spec, bool):
            raise ConfigError(f"tune `require_spec` must be true or false, got {self.require_spec!r}")
        p = self.infeasible_penalty
        if not (isinstance(p, int | float) and not isinstance(p, bool) and p > 0):
            raise ConfigError(f"tune `infeasible_penalty` must be a positive number [m], got {p!r}")
        if self.fresh_seeds is not None and not (
                self.fresh_seeds and all(isinstance(s, int) and not isinstance(s, bool) for s in self.fresh_seeds)):
            raise ConfigError(f"tune `fresh_seeds` must be a non-empty list of integers, got {self.fresh_seeds!r}")

    def fresh(self, seeds: tuple[int, ...]) -> tuple[int, ...]:
        """The re-run seeds: ``fresh_seeds``, or 1000 + each tuning seed."""
        return self.fresh_seeds if self.fresh_seeds is not None else tuple(1000 + s for s in seeds)


def tune_settings(data: Mapping[str, Any], *, source: str = "tune", **overrides: Any) -> TuneSettings:
    """:class:`TuneSettings` from a ``[tune]`` table, with ``overrides`` (not None) on top.

    Raises:
        ConfigError: an unknown key or a bad value, named with ``source``.
    """
    data = dict(data)
    known = {f.name for f in dataclasses.fields(TuneSettings)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{source}: [tune] has unknown key {unknown[0]!r}; known: {', '.join(sorted(known))}")
    for k in ("margins", "fresh_seeds"):
        if isinstance(data.get(k), list):
            data[k] = tuple(data[k])
    if isinstance(data.get("infeasible_penalty"), int) and not isinstance(data["infeasible_penalty"], bool):
        data["infeasible_penalty"] = float(data["infeasible_penalty"])
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return TuneSettings(**data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
