r"""The contract envelope: the largest robot imperfection for which each contract still holds.

For a scenario, a tracking mode and a knob (``knobs.asymmetry``: the left wheel turns (1 − a) times as fast
as commanded; ``knobs.command_latency`` [s]), :func:`contract_envelope` finds by bisection the largest value
x in [low, high] at which a contract holds on *every* seed, for each of P1 (the thesis tube; in hardware
mode P1.hw, the go-to-point's own promise), P2, P3 and the specification. Every run is one sweep point
(:func:`hiercon_mj.experiments.points.run_point`, the sweep machinery: same overrides, same rows), and
runs are cached, so the contracts' bisections share them.

Bisection assumes that a contract that breaks at x also breaks above x (one edge). That is checked, not
assumed silently: every value evaluated below a reported edge must hold and every value above it must
fail; otherwise the result says ``monotone = false`` and lists the values that disagree.
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from hiercon_mj.errors import ConfigError

#: Knobs the envelope can bisect over: key → unit.
KNOBS = {"knobs.asymmetry": "", "knobs.command_latency": "s"}


@dataclasses.dataclass(frozen=True)
class Edge:
    """One contract's envelope: it holds on every seed up to ``holds_up_to``, and fails at ``fails_at``.

    ``holds_up_to`` is ``None`` when it fails already at ``low``; ``fails_at`` is ``None`` when it holds up
    to ``high``. The true edge lies in (holds_up_to, fails_at], at most ``tol`` wide.
    """

    contract: str
    holds_up_to: float | None
    fails_at: float | None
    monotone: bool
    disagreeing: tuple[float, ...] = ()


@dataclasses.dataclass
class Envelope:
    """The envelope of one scenario and mode over one knob."""

    scenario: str
    mode: str
    key: str
    low: float
    high: float
    tol: float
    seeds: tuple[int, ...]
    edges: dict[str, Edge]
    evaluated: dict[float, dict[str, bool]]

    def to_json(self) -> dict[str, Any]:
        return {**{k: v for k, v in dataclasses.asdict(self).items() if k not in ("edges", "evaluated")},
                "edges": {k: dataclasses.asdict(e) for k, e in self.edges.items()},
                "evaluated": {f"{x:.6g}": v for x, v in sorted(self.evaluated.items())}}


def _verdicts(row: Mapping[str, Any], mode: str) -> dict[str, bool]:
    """Which contracts held in one run's row (a failed point holds nothing)."""
    if row.get("status") != "ok":
        return {"P1": False, "P2": False, "P3": False, "spec": False}
    p1 = "contracts.P1.hw.holds" if mode == "hardware" and "contracts.P1.hw.holds" in row else "contracts.P1.holds"
    return {"P1": bool(row.get(p1)), "P2": bool(row.get("contracts.P2.holds")),
            "P3": bool(row.get("contracts.P3.holds")), "spec": bool(row.get("spec_satisfied"))}


class _Evaluator:
    """Runs (and caches) all seeds at one knob value; a value holds a contract when every seed does."""

    def __init__(self, base: dict[str, Any], base_dir: str | None, mode: str, key: str, seeds: Sequence[int],
                 fixed: Mapping[str, Any], driver: str, workdir: Path, workers: int) -> None:
        self.base, self.base_dir, self.mode, self.key = base, base_dir, mode, key
        self.seeds, self.fixed, self.driver, self.workdir = tuple(seeds), dict(fixed), driver, workdir
        self.workers = workers
        self.cache: dict[float, dict[str, bool]] = {}

    def __call__(self, x: float) -> dict[str, bool]:
        x = float(x)
        if x not in self.cache:
            self.prefetch([x])
        return self.cache[x]

    def prefetch(self, xs: Sequence[float]) -> None:
        from hiercon_mj.experiments.points import run_point

        todo = [float(x) for x in xs if float(x) not in self.cache]
        tasks = [{"key": f"{self.mode}-{x:.6g}-{s}", "params": {self.key: x}, "seed": s, "base": self.base,
                  "fixed": {**self.fixed, "tracking.mode": self.mode}, "driver": self.driver, "figures": False,
                  "run_dir": str(self.workdir / f"{self.mode}_{x:.6g}_{s}"), "base_dir": self.base_dir}
                 for x in todo for s in self.seeds]
        if self.workers > 1 and len(tasks) > 1:
            with ProcessPoolExecutor(self.workers) as pool:
                rows = list(pool.map(run_point, tasks))
        else:
            rows = [run_point(t) for t in tasks]
        for x in todo:
            mine = [_verdicts(r, self.mode) for r in rows if r["param." + self.key] == x]
            self.cache[x] = {c: all(v[c] for v in mine) for c in ("P1", "P2", "P3", "spec")}


def _bisect(holds: Callable[[float], bool], low: float, high: float, tol: float) -> tuple[float | None, float | None]:
    if not holds(low):
        return None, low
    if holds(high):
        return high, None
    lo, hi = low, high
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if holds(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi


def contract_envelope(experiment_file: str | Path, *, mode: str, key: str = "knobs.asymmetry", low: float = 0.0,
                      high: float = 0.3, tol: float = 0.0125, seeds: Sequence[int] = (0, 1),
                      fixed: Mapping[str, Any] | None = None, driver: str = "mujoco", workers: int = 1,
                      progress: Callable[[str], None] | None = None) -> Envelope:
    """The envelope of ``experiment_file`` in tracking ``mode`` over ``key`` (see the module docstring).

    Raises:
        ConfigError: an unknown mode or key, or a bad interval (named).
    """
    from hiercon_mj.experiments.config import load_experiment

    if mode not in ("thesis", "hardware"):
        raise ConfigError(f"envelope mode must be 'thesis' or 'hardware', got {mode!r}")
    if key not in KNOBS:
        raise ConfigError(f"envelope key {key!r} is not one of {', '.join(KNOBS)}")
    if not (0.0 <= low < high) or not tol > 0:
        raise ConfigError(f"envelope interval needs 0 <= low < high and tol > 0, got low={low!r}, high={high!r}, "
                          f"tol={tol!r}")
    path = Path(experiment_file)
    exp = load_experiment(path)
    with tempfile.TemporaryDirectory(prefix="hiercon-envelope-") as tmp:
        ev = _Evaluator(exp.to_dict(), str(path.parent), mode, key, seeds, fixed or {"run.laps": 1}, driver,
                        Path(tmp), workers)
        ev.prefetch([low, high])
        edges = {}
        for c in ("P1", "P2", "P3", "spec"):
            up, fail = _bisect(lambda x, c=c: ev(x)[c], low, high, tol)
            if progress:
                progress(f"{exp.name} {mode} {c}: holds up to {up}, fails at {fail}")
            bad = tuple(sorted(x for x, v in ev.cache.items()
                               if (up is not None and x <= up and not v[c]) or (fail is not None and x >= fail
                                                                                and v[c])))
            edges[c] = Edge(c, up, fail, not bad, bad)
        return Envelope(exp.name, mode, key, low, high, tol, tuple(seeds), edges, dict(ev.cache))
