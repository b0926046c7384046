"""``hiercon bench sweep``: sweep throughput (runs per minute) on each executor vs a plain sequential loop.

One 40-point sweep (lab case 1, hardware-mode bottom layer on the MuJoCo ``lab`` robot, 20 s of simulated
time per point, ``tracking.goto_k_v`` varied) is run, in the same process, as:

* baseline — a plain Python loop calling :func:`~hiercon_mj.experiments.points.run_point` on every task
  (no row store, no table, no pool);
* ``run_sweep`` with ``workers = 0`` (in this process: the loop plus the store, Parquet table, figures),
  a spawn process pool of 1 and of 2 workers, and a Dask ``LocalCluster`` of 2 single-threaded worker
  processes (its start-up is reported separately, not counted).

Each row: ``executor``, ``workers``, ``wall_s``, ``runs_per_min``, ``ratio`` (runs per minute / the
loop's). Every configuration writes into a fresh directory, so nothing is resumed. The ratio is bounded by
the machine's free cores: on a shared machine it is noisy.
"""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path
from typing import Any

from hiercon_mj.bench import BenchResult

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def _sweep(n_points: int, duration: float) -> Any:
    from hiercon_mj.experiments.sweep import sweep_from_mapping

    values = [round(1.0 + 3.0 * i / max(1, n_points - 1), 6) for i in range(n_points)]
    return sweep_from_mapping({
        "name": "bench-sweep", "base": "lab_case1.toml", "driver": "mujoco", "seeds": [0],
        "fixed": {"run.duration": duration, "run.laps": 1000, "tracking.mode": "hardware", "sim.preset": "lab"},
        "parameters": [{"key": "tracking.goto_k_v", "values": values}],
        "objective": "contracts.P1.margin", "maximize": True,
    }, base_dir=EXPERIMENTS)


def run(*, quick: bool = False) -> BenchResult:
    """``quick``: 4 points of 2 s; else 40 points of 20 s simulated time."""
    from hiercon_mj.experiments.points import run_point
    from hiercon_mj.experiments.sweep import plan_tasks, run_sweep

    n, duration = (4, 2.0) if quick else (40, 20.0)
    defn = _sweep(n, duration)
    rows: list[dict[str, Any]] = []
    extra: dict[str, Any] = {"points": n, "sim_s_per_point": duration}
    with tempfile.TemporaryDirectory(prefix="hiercon-bench-sweep-") as tmp:
        root = Path(tmp)
        run_point(plan_tasks(defn, root / "warm")[0].payload)  # set cache and imports warm for everyone

        tasks = plan_tasks(defn, root / "loop")
        t0 = time.perf_counter()
        for t in tasks:
            run_point(t.payload)
        loop_s = time.perf_counter() - t0
        rows.append({"executor": "python loop", "workers": 0, "wall_s": loop_s, "runs_per_min": 60 * n / loop_s,
                     "ratio": 1.0})

        def timed(name: str, n_workers: int, **kw: Any) -> None:
            t0 = time.perf_counter()
            res = run_sweep(defn, root / f"{name}-{n_workers}", progress=False, figures=False, **kw)
            wall = time.perf_counter() - t0
            assert len(res.ran) == n, (name, len(res.ran))
            rows.append({"executor": name, "workers": n_workers, "wall_s": wall, "runs_per_min": 60 * n / wall,
                         "ratio": loop_s / wall})

        timed("run_sweep in-process", 0, workers=0)
        timed("process pool", 1, workers=1)
        timed("process pool", 2, workers=2)
        try:
            from distributed import LocalCluster
        except ImportError:  # pragma: no cover - the sweep extra
            extra["dask"] = "not installed"
        else:
            t0 = time.perf_counter()
            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=logging.WARNING) as cl:
                extra["dask_cluster_start_s"] = time.perf_counter() - t0
                timed("dask LocalCluster", 2, scheduler=cl.scheduler_address)
    best = min(r["wall_s"] for r in rows[1:])
    return BenchResult(name="sweep", median_ms=best * 1e3, baseline_median_ms=loop_s * 1e3,
                       rows=rows, extra=extra,
                       baseline="plain Python loop of run_point over the same tasks, same process")

