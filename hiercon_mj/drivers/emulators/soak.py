"""A soak of the emulated lab: the lab driver's real threads on the wall clock for a long time, under load.

:func:`run_soak` runs :class:`~hiercon_mj.drivers.lab.LabDriver` over the emulated base station and the
loopback NatNet server (threads, wall clock — the lab's timing, not lock-step), with ``robots`` MuJoCo
robots each tracking a point that moves on its own circle (a simple go-to-point law on the mocap pose, at
the lab's command period), while ``hog`` busy-loop processes load the machine. It reports

* control-loop deadline misses: ticks that started more than one command period late, and the lateness
  distribution [s];
* the transfer thread: exchanges, late exchanges (started more than one radio period late), the shortest
  time between two USB writes seen by the emulated base station (the ≥ 4 ms cadence), USB errors;
* per robot: packets sent / acknowledged / no ack / failed / empty acks, ack ratio, the longest run of
  unacknowledged packets and the longest time between two acknowledgements;
* mocap: frames received, parse errors, the longest time between two frames;
* every watchdog trip (the soak ends at the first: the robots are stopped, as in the lab).

Used by ``hiercon lab soak``; a short version is a slow test.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
from typing import Any

import numpy as np

__all__ = ["SoakReport", "run_soak"]


def _hog(nice: int, parent: int) -> None:  # pragma: no cover - runs in a child process
    """Burn one CPU until the soak ends (terminated), or its parent is gone (checked every ~0.1 s)."""
    os.nice(nice)
    x = 0
    while os.getppid() == parent:
        for _ in range(200_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF


@dataclasses.dataclass
class SoakReport:
    """What a soak measured (times in seconds)."""

    duration: float
    robots: int
    hog: int
    hog_nice: int
    loss_rate: float = 0.0
    ticks: int = 0
    deadline_misses: int = 0
    lateness_p50: float = 0.0
    lateness_p99: float = 0.0
    lateness_max: float = 0.0
    exchanges: int = 0
    late_exchanges: int = 0
    min_write_interval: float = math.inf  # between two writes as the emulated base station saw them
    link_min_write_interval: float = math.inf  # between two write calls of the transfer thread (≥ 4 ms)
    usb_errors: int = 0
    links: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    mocap_frames: int = 0
    mocap_parse_errors: int = 0
    mocap_max_gap: float = 0.0
    watchdog_trips: list[str] = dataclasses.field(default_factory=list)
    ended_at: float = 0.0
    max_tracking_error: float = 0.0
    load_average: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = dataclasses.asdict(self)
        for k in ("min_write_interval", "link_min_write_interval"):
            d[k] = None if not math.isfinite(d[k]) else d[k]
        return d

    def lines(self) -> list[str]:
        """Human-readable summary lines."""
        out = [
            f"soak: {self.ended_at:.0f} of {self.duration:.0f} s, {self.robots} robot(s), "
            f"{self.hog} CPU hog process(es) at nice {self.hog_nice}, radio loss {self.loss_rate:.0%}, "
            f"load average {self.load_average[0]:.2f}",
            f"control loop: {self.ticks} ticks, {self.deadline_misses} deadline misses (> 1 period late); "
            f"lateness p50 {1e3 * self.lateness_p50:.2f} ms, p99 {1e3 * self.lateness_p99:.2f} ms, "
            f"max {1e3 * self.lateness_max:.1f} ms",
            f"radio: {self.exchanges} exchanges, {self.late_exchanges} late, shortest write interval "
            f"{1e3 * self.link_min_write_interval:.2f} ms (transfer thread) / {1e3 * self.min_write_interval:.2f} ms "
            f"(seen by the base station), {self.usb_errors} USB errors",
        ]
        for name, s in self.links.items():
            out.append(
                f"  {name}: {int(s['acked'])}/{int(s['sent'])} acked ({s['ack_ratio']:.2%}), "
                f"{int(s['no_ack'])} no ack, {int(s['failed'])} failed, {int(s['empty_acks'])} empty; "
                f"longest unacked run {int(s['max_consecutive_failures'])}, "
                f"longest ack gap {1e3 * s['max_ack_gap']:.1f} ms"
            )
        out.append(
            f"mocap: {self.mocap_frames} frames, {self.mocap_parse_errors} parse errors, "
            f"longest gap {1e3 * self.mocap_max_gap:.1f} ms"
        )
        out.append(f"tracking: worst distance to the moving target {1e3 * self.max_tracking_error:.1f} mm")
        out.append(f"watchdog trips: {len(self.watchdog_trips)}" + "".join(f"\n  {t}" for t in self.watchdog_trips))
        return out


def run_soak(
    duration: float = 1800.0,
    *,
    robots: int = 2,
    hog: int = 1,
    hog_nice: int = 0,
    seed: int = 0,
    loss_rate: float = 0.0,
    progress: Any = None,
) -> SoakReport:
    """Run the emulated lab for ``duration`` wall seconds with ``hog`` CPU-burning processes (see module doc);
    ``loss_rate``: probability that the emulated radio loses a packet (independently, seeded).

    Raises ``ValueError`` for a non-positive duration or robot count, or a negative hog count.
    """
    from hiercon_mj.drivers.base import WheelSpeeds
    from hiercon_mj.drivers.emulators import emulated_lab
    from hiercon_mj.drivers.lab import LabConfig
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.drivers.safety import SafetyConfig, SafetyStopError
    from hiercon_mj.planning.workspace import grid_workspace

    if not duration > 0:
        raise ValueError(f"soak `duration` must be positive, got {duration!r}")
    if not (isinstance(robots, int) and 1 <= robots <= 8):
        raise ValueError(f"soak `robots` must be 1..8, got {robots!r}")
    if not 0.0 <= loss_rate < 1.0:
        raise ValueError(f"soak `loss_rate` must be in [0, 1), got {loss_rate!r}")
    if not (isinstance(hog, int) and hog >= 0):
        raise ValueError(f"soak `hog` must be ≥ 0 processes, got {hog!r}")
    ws = grid_workspace(4, 4)  # 1 m × 1 m
    names = [f"r{i + 1}" for i in range(robots)]
    centres = [(0.25 + 0.5 * (i % 2), 0.25 + 0.5 * ((i // 2) % 2)) for i in range(robots)]
    radius, omega = 0.08, 0.4  # target circle [m], angular rate [rad/s] → 0.032 m/s
    starts = {n: (c[0] + radius, c[1], math.pi / 2) for n, c in zip(names, centres, strict=True)}
    report = SoakReport(duration, robots, hog, hog_nice, float(loss_rate))
    ctx = multiprocessing.get_context("spawn")
    hogs = [ctx.Process(target=_hog, args=(hog_nice, os.getpid()), daemon=True) for _ in range(hog)]
    for p in hogs:
        p.start()
    cfg = LabConfig(safety=SafetyConfig(loop_timeout=0.5, mocap_timeout=0.3, link_timeout=0.5), pose_timeout=0.1)
    lab = emulated_lab(MujocoDriver(ws, names), workspace=ws, config=cfg, robot_names=names, lockstep=False)
    lab.base_station.loss_rate = float(loss_rate)
    d = lab.driver
    lateness: list[float] = []
    gaps = {n: 0.0 for n in names}
    last_ack: dict[str, float | None] = dict.fromkeys(names)
    run_fail = dict.fromkeys(names, 0)
    last_frame = None
    last_write = -math.inf
    period = d.command_period
    try:
        with d:
            d.reset(poses=starts, seed=seed)
            k = 0
            while d.time < duration:
                k += 1
                t_tick = k * period
                try:
                    d.wait_until(t_tick)
                    late = d.time - t_tick
                    lateness.append(late)
                    obs = d.observe()
                    cmds = {}
                    for n, c in zip(names, centres, strict=True):
                        phase = omega * d.time
                        target = np.array([c[0] + radius * math.cos(phase), c[1] + radius * math.sin(phase)])
                        pose = obs.robots[n].pose
                        if pose is None:
                            cmds[n] = WheelSpeeds(0.0, 0.0)
                            continue
                        err = target - pose[:2]
                        report.max_tracking_error = max(report.max_tracking_error, float(np.hypot(*err)))
                        heading = math.atan2(err[1], err[0])
                        dth = math.remainder(heading - pose[2], math.tau)
                        v = min(0.06, 1.5 * float(np.hypot(*err)) + radius * omega) * max(0.0, math.cos(dth))
                        w = 3.0 * dth
                        cmds[n] = WheelSpeeds(v - 0.02 * w, v + 0.02 * w)
                    d.command(cmds)
                except SafetyStopError:
                    break
                for n in names:
                    ls = d.link_stats(n)
                    run_fail[n] = max(run_fail[n], ls.consecutive_failures)
                    t = ls.last_ack_time
                    if t is not None and last_ack[n] is not None and t > last_ack[n]:
                        gaps[n] = max(gaps[n], t - last_ack[n])
                    if t is not None:
                        last_ack[n] = t
                for t in [t for t in list(d.radio.write_times) if t > last_write]:  # every write, in order
                    if math.isfinite(last_write):
                        report.link_min_write_interval = min(report.link_min_write_interval, t - last_write)
                    last_write = t
                lf = d.mocap.last_frame_time  # type: ignore[attr-defined]
                if lf is not None and last_frame is not None and lf > last_frame:
                    report.mocap_max_gap = max(report.mocap_max_gap, lf - last_frame)
                if lf is not None:
                    last_frame = lf
                if progress is not None and k % int(60 / period) == 0:
                    progress(f"soak: {d.time:.0f} / {duration:.0f} s, {sum(x > period for x in lateness)} misses")
            report.ended_at = d.time
    finally:
        for p in hogs:
            p.terminate()
        for p in hogs:
            p.join(timeout=2.0)
    report.ticks = len(lateness)
    if lateness:
        arr = np.array(lateness)
        report.deadline_misses = int((arr > period).sum())
        report.lateness_p50, report.lateness_p99 = (float(v) for v in np.percentile(arr, [50, 99]))
        report.lateness_max = float(arr.max())
    radio = d.radio
    report.exchanges = radio.exchanges
    report.late_exchanges = radio.late
    report.min_write_interval = lab.base_station.min_write_interval()
    report.usb_errors = len(radio.errors)
    for n in names:
        ls = d.link_stats(n)
        report.links[n] = {
            "sent": ls.sent, "acked": ls.acked, "no_ack": ls.no_ack, "failed": ls.failed,
            "empty_acks": ls.empty_acks, "ack_ratio": ls.acked / ls.sent if ls.sent else 0.0,
            "max_consecutive_failures": run_fail[n], "max_ack_gap": gaps[n],
        }  # fmt: skip
    report.mocap_frames = d.mocap.frames  # type: ignore[attr-defined]
    report.mocap_parse_errors = getattr(d.mocap, "parse_errors", 0)
    report.watchdog_trips = [f"{e.kind}: {e.message}" for e in d.safety_events]
    report.load_average = os.getloadavg()
    return report
