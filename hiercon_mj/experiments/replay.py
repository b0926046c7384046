"""Replaying a recorded run's wheel commands in MuJoCo (the core of calibration and comparison).

A recorded run (a run directory or its ``log.mcap``, :mod:`hiercon_mj.runtime.log`) holds, per robot,
the wheel commands sent (``/robot/{r}/wheels``) and what the pose source saw
(``/robot/{r}/pose_observed``). :func:`load_replay_data` extracts them; :class:`Replayer` sends the same
commands, at the same driver times, to a noise-free :class:`~hiercon_mj.drivers.mujoco.MujocoDriver`
with candidate knobs and returns the simulated poses at the observation times.

Multiple shooting: the log is cut into segments of ``segment_s`` seconds. The first starts from the
logged start pose at rest (as the run did); each later one re-anchors the simulated robot at the
observed pose (a 5-sample local quadratic fit, unbiased on smooth motion, see ``_anchor``) keeping
its velocities, so an
open-loop drift (motor noise, a wrong guess) does not accumulate over the whole run and the segments are
(nearly) independent — which the bootstrap in :mod:`hiercon_mj.experiments.calibrate` relies on.

A team run is replayed one robot at a time (each alone in the arena; contacts between robots are not
reproduced).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from hiercon_mj.drivers.base import WheelSpeeds, wrap_angle
from hiercon_mj.errors import ConfigError
from hiercon_mj.runtime.log import RunLog, read_run


@dataclasses.dataclass(frozen=True)
class ReplayData:
    """One robot's commands and observations from a recorded run.

    Attributes:
        robot: robot name.
        t_cmd: ``(K,)`` command times [s]; ``cmd``: ``(K, 2)`` wheel set-points (left, right) [m/s].
        t_obs: ``(M,)`` observation times [s]; ``obs``: ``(M, 3)`` observed (x, y, θ) [m, m, rad]
            (NaN where invalid); ``valid``: ``(M,)`` bool.
        speeds: ``(M, 2)`` measured wheel speeds reported with each observation [m/s] (NaN if absent).
        truth: ``(M, 3)`` ground-truth poses when the log has them (simulated runs), else None.
        odometry: ``(M, 3)`` the firmware odometry (x, y, θ) reported with each observation, else None.
        pose_time: ``(M,)`` when each pose sample was taken [s] (the driver's ``pose_time``), else None.
        start: ``(3,)`` start pose (x, y, θ).
        sim: the run's :class:`~hiercon_mj.sim.SimConfig` (timestep, observation and command periods).
        workspace: the run's workspace.
        run: the :class:`~hiercon_mj.runtime.log.RunLog` it came from.
    """

    robot: str
    t_cmd: np.ndarray
    cmd: np.ndarray
    t_obs: np.ndarray
    obs: np.ndarray
    valid: np.ndarray
    speeds: np.ndarray
    truth: np.ndarray | None
    start: np.ndarray
    sim: Any
    workspace: Any
    run: RunLog
    odometry: np.ndarray | None = None
    pose_time: np.ndarray | None = None

    @property
    def duration(self) -> float:
        return float(max(self.t_cmd[-1] if len(self.t_cmd) else 0.0, self.t_obs[-1] if len(self.t_obs) else 0.0))


def run_sim_config(run: RunLog) -> Any:
    """The :class:`~hiercon_mj.sim.SimConfig` of a recorded run (its ``config.toml``; defaults if absent)."""
    from hiercon_mj.config import from_mapping
    from hiercon_mj.sim import SimConfig

    data = dict((run.config or {}).get("sim") or {})
    return from_mapping(SimConfig, data, prefix="sim") if data else SimConfig()


def run_workspace(run: RunLog) -> Any:
    """The workspace of a recorded run (from ``config.toml``, else the cells in ``/run/info``)."""
    from hiercon_mj.planning.workspace import Workspace, make_cell

    cells = run.info.get("cells")
    if cells:
        return Workspace([make_cell(c["name"], np.asarray(c["vertices"], float), label=c.get("label"))
                          for c in cells])
    if run.config and "workspace" in run.config:
        from hiercon_mj.config import from_mapping
        from hiercon_mj.planning.config import WorkspaceConfig
        from hiercon_mj.planning.workspace import workspace_from_config

        return workspace_from_config(from_mapping(WorkspaceConfig, run.config["workspace"], prefix="workspace"))
    raise ConfigError(f"run {str(run.path)!r} has neither cells in /run/info nor a [workspace] in config.toml")


def load_replay_data(source: str | Path | RunLog, robot: str | None = None) -> ReplayData:
    """Commands and observations of ``robot`` (default: the first robot) from a run directory or log.

    Raises:
        ConfigError: unknown robot, or a log without wheel commands or observations (named).
        FileNotFoundError: no log there.
    """
    run = source if isinstance(source, RunLog) else read_run(source)
    robots = run.robots
    if not robots:
        raise ConfigError(f"run {str(run.path)!r} has no robots in its log")
    name = robot or robots[0]
    if name not in robots:
        raise ConfigError(f"robot {name!r} is not in run {str(run.path)!r}; robots: {', '.join(robots)}")
    wheels = run.robot(name, "wheels")
    po = run.robot(name, "pose_observed")
    if len(wheels) == 0:
        raise ConfigError(f"run {str(run.path)!r} has no wheel commands for robot {name!r} (/robot/{name}/wheels)")
    if len(po) == 0:
        raise ConfigError(f"run {str(run.path)!r} has no observed poses for robot {name!r}")
    t_cmd = np.asarray(wheels.t, float)
    cmd = wheels.stack("left", "right")
    t_obs = np.asarray(po.t, float)
    obs = po.stack("x", "y", "theta")
    valid = np.asarray(po["valid"], bool) & np.all(np.isfinite(obs), axis=1)
    obs[~valid] = np.nan
    speeds = po.stack("wheel_left", "wheel_right") if "wheel_left" in po.fields else np.full((len(po), 2), np.nan)
    pt = run.robot(name, "pose_true")
    truth = None
    if len(pt) == len(po) and len(pt):
        truth = pt.stack("x", "y", "theta")
    starts = run.info.get("start_poses") or {}
    if name in starts:
        start = np.asarray(starts[name], float)
    elif truth is not None:
        start = truth[0].copy()
    else:
        start = obs[np.flatnonzero(valid)[0]].copy()
    odometry = po.stack("odom_x", "odom_y", "odom_theta") if "odom_x" in po.fields else None
    pose_time = None
    if "pose_time" in po.fields:
        pose_time = np.array([np.nan if v is None else v for v in po["pose_time"]], dtype=float)
    return ReplayData(name, t_cmd, cmd, t_obs, obs, valid, speeds, truth, start, run_sim_config(run),
                      run_workspace(run), run, odometry, pose_time)


def segments(data: ReplayData, segment_s: float) -> list[tuple[int, int]]:
    """Observation index ranges ``[i0, i1)`` of consecutive segments of about ``segment_s`` seconds.

    Raises:
        ValueError: ``segment_s`` not positive.
    """
    if not (isinstance(segment_s, int | float) and segment_s > 0):
        raise ValueError(f"`segment_s` must be a positive duration [s], got {segment_s!r}")
    t = data.t_obs
    edges = np.arange(0.0, t[-1] + segment_s, segment_s)
    idx = np.searchsorted(t, edges - 1e-9)
    out = []
    for a, b in itertools.pairwise(idx):
        if b - a >= 5:
            out.append((int(a), int(b)))
    if out and out[-1][1] < len(t):
        out[-1] = (out[-1][0], len(t))
    return out


#: Half-width of the anchor's smoothing window [s] (5 samples at the 10 ms pose period).
ANCHOR_HALF_WINDOW_S = 0.025


def _sample_times(data: ReplayData, sel: np.ndarray) -> np.ndarray:
    """Times the pose samples ``sel`` show, up to the pose latency: t_obs minus the sub-period part of
    their age (t_obs − pose_time modulo the observation period; one physics step without ``pose_time``).

    Whole observation periods of age are the pose latency, which the replay models as command latency
    (module docstring of :mod:`hiercon_mj.experiments.calibrate`), so they are not taken off.
    """
    t = data.t_obs[sel]
    T = float(data.sim.observation_period)
    if data.pose_time is None:
        return t - float(data.sim.timestep)
    age = t - data.pose_time[sel]
    age = np.where(np.isfinite(age), age, float(data.sim.timestep))
    sub = age - T * np.floor(age / T + 1e-6)
    return t - sub


def _anchor(data: ReplayData, i: int) -> np.ndarray | None:
    """Pose for re-anchoring a segment at observation ``i``: where the robot is at t_i, up to the pose latency.

    Samples are placed at the times they show (:func:`_sample_times`: a MuJoCo pose sample is one physics
    step old, or none, depending on where the step boundary falls). Within ±:data:`ANCHOR_HALF_WINDOW_S`
    of t_i, with 3 or more valid samples: a least-squares quadratic in time per coordinate (θ unwrapped)
    evaluated at t_i — the 5-point Savitzky–Golay smoother at the 10 ms pose period, exact for cubic
    motion at the centre and averaging the noise (std × 0.70); a plain mean would be biased on curves by
    ~ v²·Δt²/R. With sparser samples (a log written at 50 ms): sample i moved to t_i by the velocity of its
    neighbours — no smoothing, no curvature bias.
    """
    t = data.t_obs
    lo, hi = max(0, i - 2), min(len(t), i + 3)
    sel = np.arange(lo, hi)
    sel = sel[data.valid[sel] & (np.abs(t[sel] - t[i]) <= ANCHOR_HALF_WINDOW_S + 1e-9)]
    if len(sel) >= 3:
        p = data.obs[sel].copy()
        p[:, 2] = np.unwrap(p[:, 2])
        A = np.vander(_sample_times(data, sel) - t[i], 3)  # columns dt², dt, 1: the constant is the last
        coef, *_ = np.linalg.lstsq(A, p, rcond=None)
        out = coef[-1].copy()
    else:
        near = np.array([j for j in (i - 1, i, i + 1) if 0 <= j < len(t) and data.valid[j]], dtype=int)
        if not len(near):
            return None
        p = data.obs[near].copy()
        p[:, 2] = np.unwrap(p[:, 2])
        ts = _sample_times(data, near)
        k = int(np.flatnonzero(near == i)[0]) if i in near else 0
        out = p[k].copy()
        if len(near) >= 2:
            out = out + (p[-1] - p[0]) / (ts[-1] - ts[0]) * (t[i] - ts[k])
    out[2] = (out[2] + math.pi) % (2 * math.pi) - math.pi
    return out


@dataclasses.dataclass
class ReplayResult:
    """Simulated signals at the observation times, as the driver's pose source, wheel-speed measurement
    and firmware odometry report them: ``pose (M, 3)``, ``speeds (M, 2)``, ``odometry (M, 3)`` (the last
    two NaN / None unless asked for)."""

    pose: np.ndarray
    speeds: np.ndarray
    odometry: np.ndarray | None = None


class Replayer:
    """Replays one robot's logged commands in MuJoCo under candidate knobs.

    Args:
        data: from :func:`load_replay_data`.
        segment_s: multiple-shooting segment length [s] (``math.inf``: one open-loop replay from the start).
        anchor_source: ``"observed"`` (the pose source, what a real log has) or ``"truth"``.
        reuse_driver: keep one MuJoCo driver and swap its knobs between replays (see :meth:`run`).
    """

    def __init__(self, data: ReplayData, *, segment_s: float = 2.0, anchor_source: str = "observed",
                 reuse_driver: bool = True) -> None:
        if anchor_source not in ("observed", "truth"):
            raise ValueError(f"`anchor_source` must be 'observed' or 'truth', got {anchor_source!r}")
        if anchor_source == "truth" and data.truth is None:
            raise ConfigError("the log has no ground-truth poses to anchor on")
        self.data = data
        self.segment_s = float(segment_s)
        self.segs = segments(data, segment_s) if math.isfinite(segment_s) else [(0, len(data.t_obs))]
        self.anchor_source = anchor_source
        self.reuse_driver = bool(reuse_driver)
        self._driver: Any = None
        self.n_evals = 0
        self._anchors: dict[int, np.ndarray | None] = {}
        for k, (i0, _) in enumerate(self.segs):
            if k == 0:
                continue
            self._anchors[i0] = (data.truth[i0].copy() if anchor_source == "truth" else _anchor(data, i0))

    def segment_of(self) -> np.ndarray:
        """``(M,)`` segment index of every observation (-1: outside all segments)."""
        out = np.full(len(self.data.t_obs), -1)
        for k, (a, b) in enumerate(self.segs):
            out[a:b] = k
        return out

    def run(self, knobs: Any, *, seed: int = 0, speeds: bool = False) -> ReplayResult:
        """Replay on a MuJoCo robot with ``knobs`` (a :class:`~hiercon_mj.sim.RobotKnobs`); noise knobs act
        with ``seed``. ``speeds``: also record the measured wheel speeds and the odometry (else NaN / None)."""
        return self.run_driver(self._mujoco(knobs), seed=seed, speeds=speeds)

    def _mujoco(self, knobs: Any) -> Any:
        """A MuJoCo driver with ``knobs``. Compiling the arena is ~70 % of a short replay, so one driver is
        kept and its knobs swapped with :meth:`MujocoDriver.set_knobs` (reset() then starts from scratch).
        Equality with a fresh driver is tested (tests/test_calibrate_recovery.py)."""
        from hiercon_mj.drivers.mujoco import MujocoDriver

        d = self.data
        drv = self._driver
        if drv is not None and self.reuse_driver:
            drv.set_knobs(d.robot, knobs)
            return drv
        if drv is not None:
            drv.close()
        self._driver = MujocoDriver(d.workspace, [d.robot], sim=d.sim, knobs={d.robot: knobs})
        return self._driver

    def close(self) -> None:
        """Close the kept MuJoCo driver (idempotent)."""
        if self._driver is not None:
            self._driver.close()
            self._driver = None

    def run_driver(self, drv: Any, *, seed: int = 0, speeds: bool = False) -> ReplayResult:
        """Replay on any :class:`~hiercon_mj.drivers.base.Driver` holding the robot (not closed here).

        Re-anchoring needs a MuJoCo driver (it moves the free joint); with another driver only a
        single-segment (open-loop) replayer is allowed.

        Raises:
            ConfigError: segments to re-anchor on a driver without a MuJoCo model.
        """
        d = self.data
        self.n_evals += 1
        anchors = {j: a for j, a in self._anchors.items() if a is not None}
        has_model = hasattr(drv, "model") and hasattr(drv, "data")
        if anchors and not has_model:
            raise ConfigError("re-anchored (multiple-shooting) replay needs the MuJoCo driver; use segment_s=inf")
        drv.reset(poses={d.robot: tuple(d.start)}, seed=seed)
        free_q, free_v = _free_joint(drv, d.robot) if anchors else (0, 0)
        site = mujoco.mj_name2id(drv.model, mujoco.mjtObj.mjOBJ_SITE, f"{d.robot}/pose") if anchors else -1
        M = len(d.t_obs)
        pose = np.full((M, 3), np.nan)
        out_speeds = np.full((M, 2), np.nan)
        out_odom = np.full((M, 3), np.nan) if speeds else None
        truth = drv.true_pose
        k = 0
        K = len(d.t_cmd)
        t_cmd, cmd = d.t_cmd, d.cmd
        name = d.robot
        for j in range(M):
            tj = d.t_obs[j]
            # commands strictly before this observation time are sent first; at equal times the runtime
            # observes first, then commands (so they act after this sample)
            while k < K and t_cmd[k] < tj - 1e-9:
                drv.wait_until(t_cmd[k])
                drv.command({name: WheelSpeeds(float(cmd[k, 0]), float(cmd[k, 1]))})
                k += 1
            drv.wait_until(tj)
            if j in anchors:
                _teleport(drv, free_q, free_v, anchors[j], site=site)
            # the pose source's view (sensor path, noise-free knobs), as the log's pose_observed
            ro = drv.observe().robots[name]
            if ro.pose is not None:
                pose[j] = ro.pose
            elif (tp := truth(name)) is not None:
                pose[j] = tp
            if speeds:
                out_speeds[j] = ro.wheel_speeds
                out_odom[j] = ro.odometry  # type: ignore[index]
        return ReplayResult(pose, out_speeds, out_odom)


def _free_joint(drv: Any, robot: str) -> tuple[int, int]:
    m = drv.model
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{robot}/chassis")
    while body > 0:
        j = m.body_jntadr[body]
        if j >= 0 and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            return int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
        body = m.body_parentid[body]
    raise ConfigError(f"robot {robot!r} has no free joint in the replay model")


def _teleport(drv: Any, qa: int, va: int, pose: np.ndarray, *, site: int = -1) -> None:
    """Move the robot to ``pose`` (x, y, yaw), keeping its tilt, height and speed in its own frame.

    ``pose`` is what the pose source sees: the position of the ``site`` (the robot's ``pose`` site, id;
    -1: the free body's origin). With the chassis tilted the site is not above the free joint's origin,
    so the position is corrected until the site lands on ``pose``.

    The yaw change is a rotation about the world z axis applied to the current orientation, so the
    chassis' small pitch and roll on its wheels and caster are kept (resetting them to level makes the
    robot re-settle on its contacts and slip a little, biasing a fit); the world-frame linear velocity
    is rotated with it, the body-frame angular velocity and the wheels are untouched.
    """
    m, d = drv.model, drv.data
    q = d.qpos[qa + 3: qa + 7].copy()
    w, x, y, z = q
    th_old = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    dth = float(pose[2]) - th_old
    c, s = math.cos(dth), math.sin(dth)
    rot = np.array([math.cos(dth / 2), 0.0, 0.0, math.sin(dth / 2)])
    q_new = np.zeros(4)
    mujoco.mju_mulQuat(q_new, rot, q)
    v = d.qvel[va: va + 3].copy()
    d.qpos[qa: qa + 2] = pose[:2]
    d.qpos[qa + 3: qa + 7] = q_new
    d.qvel[va] = c * v[0] - s * v[1]
    d.qvel[va + 1] = s * v[0] + c * v[1]
    if site >= 0:
        mujoco.mj_kinematics(m, d)
        d.qpos[qa: qa + 2] += np.asarray(pose[:2], dtype=float) - d.site_xpos[site][:2]
    mujoco.mj_forward(m, d)


def pose_residuals(data: ReplayData, sim: ReplayResult, *, heading_scale: float = 0.05,
                   skip_first: Sequence[int] = ()) -> np.ndarray:
    """``(M, 3)`` residuals observed − simulated: x, y [m] and heading [rad] × ``heading_scale`` [m/rad]
    (NaN where the observation is invalid or outside a segment)."""
    r = np.full((len(data.t_obs), 3), np.nan)
    r[:, :2] = data.obs[:, :2] - sim.pose[:, :2]
    r[:, 2] = heading_scale * wrap_angle(data.obs[:, 2] - sim.pose[:, 2])
    r[~data.valid] = np.nan
    for i in skip_first:
        r[i] = np.nan
    return r
