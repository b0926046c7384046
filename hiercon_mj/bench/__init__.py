"""Benchmarks behind ``hiercon bench NAME``.

A benchmark is a module ``hiercon_mj.bench.<name>`` with ``run(*, quick: bool = False) -> BenchResult``.
Every benchmark runs its baseline in the same process and reports ours against it as a ratio; numbers
are never asserted in unit tests (a test only checks that a benchmark runs with ``quick=True``).
"""

from __future__ import annotations

import dataclasses
import importlib
import statistics
import time
from collections.abc import Callable
from typing import Any

#: Known benchmark names (each a module in this package).
BENCHMARKS: tuple[str, ...] = ("planning", "mpc", "tracker", "physics", "fullstack", "liveview", "rollout",
                                 "sweep")


@dataclasses.dataclass
class BenchResult:
    """One benchmark's figures. Times in milliseconds; ``speedup`` = baseline / ours."""

    name: str
    median_ms: float
    baseline_median_ms: float
    rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    baseline: str = ""

    @property
    def speedup(self) -> float:
        return self.baseline_median_ms / self.median_ms if self.median_ms > 0 else float("inf")

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "median_ms": self.median_ms,
            "baseline_median_ms": self.baseline_median_ms,
            "speedup": self.speedup,
            "baseline": self.baseline,
            "rows": self.rows,
            **self.extra,
        }


def time_calls(fn: Callable[[], object], *, repeat: int, warmup: int = 1) -> list[float]:
    """Wall times [ms] of ``repeat`` calls of ``fn`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def p95(xs: list[float]) -> float:
    ys = sorted(xs)
    return float(ys[min(len(ys) - 1, int(round(0.95 * (len(ys) - 1))))])


def run_benchmark(name: str, *, quick: bool = False) -> BenchResult:
    """Run benchmark ``name``. Raises ``ValueError`` naming the known benchmarks for an unknown one."""
    if name not in BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; known: {', '.join(BENCHMARKS)}")
    module = importlib.import_module(f"hiercon_mj.bench.{name}")
    return module.run(quick=quick)
