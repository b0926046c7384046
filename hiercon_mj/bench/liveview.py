"""``hiercon bench liveview``: the wall-time cost of ``hiercon run --view`` (the meshcat live view).

Ours = a whole run of the hierarchy (planner → MPC → tracker → driver) with its run log teed into a
:class:`~hiercon_mj.viz.live.LiveView` (:class:`~hiercon_mj.viz.live.LogTee`), drawing at its default
rate limit; baseline = the same run with the plain log writer, in the same process, alternating
ours/baseline. Runs: ``experiments/team3.toml`` (three robots) and ``experiments/thesis_ch7.toml`` (one
robot) on the MuJoCo driver (rtf ~ a few × real time, so the view draws many frames). The meshcat server
is started once, before timing (its start cost is reported separately as ``server_start_ms``); no
browser is connected (a connected browser adds work only in the server and browser processes).

Rows: ``experiment``, ``driver``, ``sim_s``, ``ours_ms``, ``baseline_ms``, ``overhead_pct`` (ours /
baseline − 1, medians over repeats, after one untimed warm-up run), ``draws`` and ``draw_ms`` (per run,
ours; the drawing runs in the view's thread), ``view_ms_per_draw``, ``baseline_spread_pct`` ((max − min) /
median of the baseline's repeats: the run-to-run noise the overhead is to be read against),
``final_flush_ms`` (the view catching up on the last frame after the run ends, not counted in
``ours_ms``), ``cpu_overhead_pct`` (CPU time of this process, all threads, ours / baseline − 1: far less sensitive to
other load on the machine than wall time) and ``server_cpu_ms`` (CPU time of the meshcat server process
during a run, from /proc; NaN where unavailable), and the direct measure ``view_cost_pct``: the view's own
time in this process — the wall time of every ``on_message`` call in the loop's thread plus the drawing
thread's CPU time (``time.thread_time``) — over the baseline's wall time (``view_ms``: that sum, per run).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

from hiercon_mj.bench import BenchResult, median
from hiercon_mj.resources import scenario_path

_EXPERIMENTS = scenario_path().parent  # the shipped scenarios (package data)


def _proc_cpu_s(pid: int) -> float | None:
    """CPU time [s] (user + system) of process ``pid`` from /proc (Linux); ``None`` elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _timed_tee(writer, view):
    """A :class:`LogTee` that also sums the wall time of the view's part of each write (``.view_s``)."""
    from hiercon_mj.viz.live import LogTee

    class TimedTee(LogTee):
        view_s = 0.0

        def write(self, topic, t, message):
            self.writer.write(topic, t, message)
            t0 = time.perf_counter()
            self.view.on_message(topic, t, message)
            self.view_s += time.perf_counter() - t0

        def write_robot(self, robot, kind, t, message):
            self.writer.write_robot(robot, kind, t, message)
            t0 = time.perf_counter()
            self.view.on_message(f"/robot/{robot}/{kind}", t, message)
            self.view_s += time.perf_counter() - t0

    return TimedTee(writer, view)


def _run_once(exp, comps, out: Path, view) -> tuple[float, float, dict]:
    from hiercon_mj.runtime.hierarchy import Hierarchy
    from hiercon_mj.runtime.log import RunDirectory, RunLogWriter
    from hiercon_mj.runtime.setup import make_driver

    rd = RunDirectory(out).create()
    driver = make_driver(exp, comps.workspace, exp.run.driver)
    writer = RunLogWriter(rd.log, flush_period_s=exp.run.log_flush_period)
    log = _timed_tee(writer, view) if view is not None else writer
    before = dataclasses.replace(view.stats) if view is not None else None
    server_cpu0 = _proc_cpu_s(view.server.pid) if view is not None else None
    t0, c0 = time.perf_counter(), time.process_time()
    flush_s = 0.0
    try:
        Hierarchy(exp, comps, driver, log=log).run()
    finally:
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if view is not None:
            # The view catching up on the last frame after the run is not part of the run's time.
            t1 = time.perf_counter()
            view.flush()
            flush_s = time.perf_counter() - t1
        log.close()
        driver.close()
    stats: dict = {}
    if view is not None and before is not None:
        server_cpu1 = _proc_cpu_s(view.server.pid)
        stats = {"flush_s": flush_s, "draws": view.stats.draws - before.draws,
                 "draw_s": view.stats.draw_s - before.draw_s,
                 "draw_cpu_s": view.stats.draw_cpu_s - before.draw_cpu_s, "input_s": log.view_s,
                 "server_cpu_s": (server_cpu1 - server_cpu0) if server_cpu0 is not None and server_cpu1 is not None
                 else float("nan")}
    return wall, cpu, stats


def run(*, quick: bool = False) -> BenchResult:
    """Run the benchmark; ``quick``: one 3 s run each of ours and the baseline, thesis_ch7 only."""
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.runner import with_run_options
    from hiercon_mj.runtime.setup import build_components
    from hiercon_mj.viz.live import LiveView
    from hiercon_mj.viz.server import MeshcatServer

    cases = [("thesis_ch7.toml", 3.0)] if quick else [("thesis_ch7.toml", 20.0), ("team3.toml", 20.0)]
    repeat = 1 if quick else 3
    rows = []
    t0 = time.perf_counter()
    server = MeshcatServer()
    server_start_ms = (time.perf_counter() - t0) * 1e3
    all_ours, all_base = [], []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for name, duration in cases:
                path = _EXPERIMENTS / name
                exp = with_run_options(load_experiment(path), driver="mujoco", duration=duration)
                exp = exp.replace(run=dataclasses.replace(exp.run, status_period=0.0))
                comps = build_components(exp, base_dir=path.parent)
                names = [r.name for r in exp.robots]
                view = LiveView(comps.workspace, names, server=server, out=None)
                _run_once(exp, comps, Path(tmp) / f"{name}-warmup", None)  # first-run costs (solver setup...)
                ours, base, ours_cpu, base_cpu, draws, draw_s, server_cpu, flush = [], [], [], [], [], [], [], []
                direct = []
                for k in range(repeat):
                    w, c, st = _run_once(exp, comps, Path(tmp) / f"{name}-{k}-view", view)
                    ours.append(w)
                    ours_cpu.append(c)
                    draws.append(st["draws"])
                    flush.append(st["flush_s"])
                    draw_s.append(st["draw_s"])
                    server_cpu.append(st["server_cpu_s"])
                    direct.append(st["input_s"] + st["draw_cpu_s"])
                    w, c, _ = _run_once(exp, comps, Path(tmp) / f"{name}-{k}-base", None)
                    base.append(w)
                    base_cpu.append(c)
                view.close()
                om, bm = median(ours), median(base)
                all_ours.append(om)
                all_base.append(bm)
                rows.append({
                    "experiment": name, "driver": "mujoco", "sim_s": duration, "ours_ms": om * 1e3,
                    "baseline_ms": bm * 1e3, "overhead_pct": (om / bm - 1) * 100, "draws": int(median(draws)),
                    "draw_ms": median(draw_s) * 1e3,
                    "view_ms_per_draw": median(draw_s) * 1e3 / max(median(draws), 1),
                    "baseline_spread_pct": (max(base) - min(base)) / bm * 100,
                    "cpu_overhead_pct": (median(ours_cpu) / median(base_cpu) - 1) * 100,
                    "view_cost_pct": median(direct) / bm * 100,
                    "view_ms": median(direct) * 1e3,
                    "server_cpu_ms": median(server_cpu) * 1e3,
                    "final_flush_ms": median(flush) * 1e3,
                })
    finally:
        server.close()
    return BenchResult(name="liveview", median_ms=sum(all_ours) * 1e3, baseline_median_ms=sum(all_base) * 1e3,
                       rows=rows, extra={"server_start_ms": server_start_ms}, baseline="run without --view")
