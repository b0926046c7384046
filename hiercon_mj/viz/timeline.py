"""A recorded run resampled on a frame clock: what the replay and the video draw at each frame.

From the log alone (:func:`hiercon_mj.runtime.log.read_run`): the workspace and robots from ``/run/info``,
robot poses from ``pose_true`` (ground truth), ``pose_observed`` (valid samples only) or ``estimate``,
references from ``reference``, MPC predictions from ``mpc`` (successful solves), plans from ``/plan``.

Resampling: frame ``k`` is at ``t_k = t0 + k / fps``; x, y are linearly interpolated between log samples
and θ is interpolated on its unwrapped sequence, then wrapped to (-π, π]; before the first sample / after
the last the first / last value is held. Between two log samples spaced Δ apart the linear interpolant
is within ``Δ² · max|p̈| / 8`` of the true path (the standard bound); at the 10 ms pose period of a run
that is below 1e-5 m for the Elisa-3's accelerations.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.planning.workspace import Workspace
from hiercon_mj.runtime.log import RunLog, read_run
from hiercon_mj.viz.live import plan_paths
from hiercon_mj.viz.scene import workspace_from_info

#: Pose sources, in the order ``"auto"`` tries them.
POSE_SOURCES: tuple[str, ...] = ("true", "observed", "estimate")


@dataclasses.dataclass(frozen=True)
class RobotTrack:
    """One robot on the frame clock.

    Attributes:
        poses: ``(F, 3)`` x [m], y [m], θ [rad] at the frame times.
        references: ``(F, 2)`` reference position [m] at the frame times (NaN before the first reference),
            or ``None`` if the log has none.
        mpc_t: ``(M,)`` times [s] of successful MPC solves.
        mpc_points: ``M`` arrays ``(N + 1, 2)`` of predicted positions [m].
        samples: ``(S, 4)`` the raw pose samples (t, x, y, θ) used (for trails).
    """

    poses: np.ndarray
    references: np.ndarray | None
    mpc_t: np.ndarray
    mpc_points: list[np.ndarray]
    samples: np.ndarray

    def mpc_at(self, t: float) -> np.ndarray | None:
        """The newest prediction ``(N + 1, 2)`` solved at or before ``t`` [s], or ``None``."""
        k = int(np.searchsorted(self.mpc_t, t + 1e-9, side="right")) - 1
        return self.mpc_points[k] if k >= 0 else None


@dataclasses.dataclass(frozen=True)
class Timeline:
    """A run on a frame clock (see the module docstring).

    Attributes:
        workspace: rebuilt from ``/run/info``'s cells.
        robots: robot names, in the run's order.
        times: ``(F,)`` frame times [s].
        fps: frames per second of run time.
        source: the pose source used (``"true"``, ``"observed"`` or ``"estimate"``).
        tracks: robot → :class:`RobotTrack`.
        plans: ``(t, {robot: cells})`` for each successful ``/plan`` event, in time order.
        info: the ``/run/info`` message.
    """

    workspace: Workspace
    robots: tuple[str, ...]
    times: np.ndarray
    fps: float
    source: str
    tracks: dict[str, RobotTrack]
    plans: list[tuple[float, dict[str, list[str]]]]
    info: dict[str, Any]

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    def plan_at(self, t: float) -> dict[str, list[str]] | None:
        """The newest plan made at or before ``t`` [s] (``None`` before the first)."""
        best = None
        for tp, paths in self.plans:
            if tp <= t + 1e-9:
                best = paths
        return best


def interpolate_poses(samples: np.ndarray, times: np.ndarray) -> np.ndarray:
    """``(F, 3)`` poses at ``times`` from ``(S, 4)`` samples (t, x, y, θ) (see the module docstring).

    Raises:
        ValueError: no samples, or sample times that decrease.
    """
    s = np.asarray(samples, dtype=float)
    if s.ndim != 2 or s.shape[1] != 4 or len(s) == 0:
        raise ValueError(f"`samples` must be a non-empty (S, 4) array of (t, x, y, theta), got shape {s.shape}")
    if np.any(np.diff(s[:, 0]) < 0):
        raise ValueError("pose sample times must not decrease")
    th = np.unwrap(s[:, 3])
    out = np.column_stack([np.interp(times, s[:, 0], s[:, 1]), np.interp(times, s[:, 0], s[:, 2]),
                           np.interp(times, s[:, 0], th)])
    out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return out


def _pose_samples(log: RunLog, robot: str, source: str) -> np.ndarray:
    kind = {"true": "pose_true", "observed": "pose_observed", "estimate": "estimate"}[source]
    tp = log.robot(robot, kind)
    if not len(tp):
        return np.zeros((0, 4))
    s = tp.stack("t", "x", "y", "theta")
    if source == "observed" and "valid" in tp.fields:
        s = s[np.asarray(tp["valid"], dtype=bool)]
    return s[np.all(np.isfinite(s), axis=1)]


def load_timeline(run: RunLog | str | Path, *, fps: float = 30.0, source: str = "auto",
                  t_start: float | None = None, t_end: float | None = None) -> Timeline:
    """Read a run (a :class:`RunLog` or a run directory) and resample it at ``fps`` frames per second.

    Args:
        run: the run.
        fps: frames per second of *run* time (> 0).
        source: ``"auto"`` (true pose if logged, else observed, else estimate) or one of
            :data:`POSE_SOURCES`.
        t_start, t_end: time window [s]; default the whole log.

    Raises:
        ValueError: bad ``fps``/``source``/window, a log without ``/run/info`` cells, or a robot without
            any pose of the chosen source (named).
        FileNotFoundError: no ``log.mcap`` in the directory.
    """
    if not (isinstance(fps, int | float) and fps > 0 and math.isfinite(fps)):
        raise ValueError(f"`fps` must be a positive number, got {fps!r}")
    if source != "auto" and source not in POSE_SOURCES:
        raise ValueError(f"`source` must be 'auto' or one of {', '.join(POSE_SOURCES)}, got {source!r}")
    log = run if isinstance(run, RunLog) else read_run(run)
    workspace = workspace_from_info(log.info)
    robots = tuple(log.robots)
    if not robots:
        raise ValueError(f"the run log in {str(log.path)!r} names no robots")
    chosen = source
    if source == "auto":
        chosen = next((s for s in POSE_SOURCES if all(len(_pose_samples(log, r, s)) for r in robots)), "")
        if not chosen:
            raise ValueError(f"the run log in {str(log.path)!r} has no poses (true, observed or estimate) "
                             f"for every robot ({', '.join(robots)})")
    samples = {r: _pose_samples(log, r, chosen) for r in robots}
    for r, s in samples.items():
        if not len(s):
            raise ValueError(f"robot {r!r} has no {chosen!r} poses in the run log")
    t0 = min(float(s[0, 0]) for s in samples.values()) if t_start is None else float(t_start)
    t1 = max(float(s[-1, 0]) for s in samples.values()) if t_end is None else float(t_end)
    if not t1 >= t0:
        raise ValueError(f"empty time window: t_start = {t0!r} s, t_end = {t1!r} s")
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    times = t0 + np.arange(n) / float(fps)
    tracks = {}
    for r in robots:
        ref_topic = log.robot(r, "reference")
        refs = None
        if len(ref_topic):
            rs = ref_topic.stack("t", "px", "py")
            rs = rs[np.all(np.isfinite(rs), axis=1)]
            if len(rs):
                refs = np.column_stack([np.interp(times, rs[:, 0], rs[:, 1]), np.interp(times, rs[:, 0], rs[:, 2])])
                refs[times < rs[0, 0] - 1e-9] = np.nan
        mpc_t, mpc_pts = [], []
        for m in log.robot(r, "mpc").messages:
            st = m.get("states")
            if m.get("success") and st:
                arr = np.asarray([[np.nan if v is None else v for v in row] for row in st], dtype=float)
                if arr.ndim == 2 and arr.shape[1] >= 2:
                    mpc_t.append(float(m["t"]))
                    mpc_pts.append(arr[:, :2])
        tracks[r] = RobotTrack(interpolate_poses(samples[r], times), refs, np.asarray(mpc_t, dtype=float),
                               mpc_pts, samples[r])
    plans = []
    for m in log.topic("/plan").messages:
        if m.get("success") and m.get("robots"):
            plans.append((float(m["t"]), plan_paths(m)))
    return Timeline(workspace, robots, times, float(fps), chosen, tracks, plans, dict(log.info))

