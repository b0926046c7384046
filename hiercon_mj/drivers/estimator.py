"""Pose estimators: what the hierarchy believes each robot's pose (x, y, θ) is.

An :class:`Estimator` turns the driver's :class:`~hiercon_mj.drivers.base.Observation` (pose-source
samples that may be missing or stale, plus on-board odometry) into one pose estimate per robot. It is
called at the estimator rate (50 Hz in the thesis) by the run-time loop, the same way in simulation and
in the lab:

* :class:`PassthroughEstimator` — the pose-source sample when there is one, else dead reckoning: the
  odometry motion since the last valid sample, composed onto that sample.
* :class:`EkfEstimator` — an extended Kalman filter per robot on the state (x, y, θ): odometry increments
  drive the prediction (process noise grows with distance travelled, angle turned and time, so the
  covariance grows through a mocap dropout), mocap poses are the measurement update, an innovation whose
  squared Mahalanobis distance exceeds a χ²(3) gate is rejected as an outlier. Latency is handled with a
  short state history: a sample taken at ``pose_time`` < now is fused at the newest history entry not later
  than ``pose_time`` and the odometry increments since are re-applied (error ≤ one estimator period of
  timestamp misalignment).

Odometry increments are taken in the odometry's own body frame, ``d = R(−θ_o,prev) (p_o − p_o,prev)``,
``Δθ = θ_o − θ_o,prev``, then rotated into the estimate's heading, so a drifted odometry frame still gives
correct *relative* motion.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np

from hiercon_mj.drivers.base import Observation, wrap_angle
from hiercon_mj.drivers.lab_config import EkfConfig
from hiercon_mj.errors import ConfigError

__all__ = [
    "EkfConfig",
    "EkfEstimator",
    "EkfStats",
    "Estimator",
    "PassthroughEstimator",
    "compose_increment",
    "make_estimator",
    "odometry_increment",
]


@runtime_checkable
class Estimator(Protocol):
    """Per-robot pose estimator. ``reset`` once per episode, then ``update`` at the estimator rate."""

    def reset(self, obs: Observation) -> None:
        """Start from the observation returned by :meth:`Driver.reset` (forgets all history)."""
        ...

    def update(self, obs: Observation) -> Mapping[str, np.ndarray]:
        """Fuse ``obs``; returns the ``(3,)`` estimate (x [m], y [m], θ [rad] in (-π, π]) per robot name."""
        ...


def odometry_increment(previous: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Relative motion ``(dx, dy, dθ)`` between two odometry poses ``(3,)``, in the earlier body frame.

    ``dx`` is forward, ``dy`` to the left [m]; ``dθ`` [rad] wrapped into (-π, π].
    """
    c, s = math.cos(previous[2]), math.sin(previous[2])
    ex, ey = current[0] - previous[0], current[1] - previous[1]
    return np.array([c * ex + s * ey, -s * ex + c * ey, wrap_angle(float(current[2] - previous[2]))])


def compose_increment(pose: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """``pose ⊕ increment``: apply a body-frame increment ``(dx, dy, dθ)`` to ``pose`` (3,)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array(
        [
            pose[0] + c * increment[0] - s * increment[1],
            pose[1] + s * increment[0] + c * increment[1],
            wrap_angle(float(pose[2] + increment[2])),
        ]
    )


def _names(obs: Observation) -> tuple[str, ...]:
    return tuple(obs.robots)


class PassthroughEstimator:
    """The pose-source sample when valid, else the last valid sample ⊕ odometry motion since."""

    def __init__(self) -> None:
        self._anchor_pose: dict[str, np.ndarray] = {}
        self._anchor_odom: dict[str, np.ndarray] = {}

    def reset(self, obs: Observation) -> None:
        """Anchor each robot at its pose (or, with no pose yet, at its odometry)."""
        self._anchor_pose.clear()
        self._anchor_odom.clear()
        for name, r in obs.robots.items():
            odom = np.asarray(r.odometry, dtype=float)
            pose = np.asarray(r.pose, dtype=float) if r.pose is not None else odom.copy()
            self._anchor_pose[name] = pose.copy()
            self._anchor_odom[name] = odom.copy()

    def update(self, obs: Observation) -> Mapping[str, np.ndarray]:
        """Returns the ``(3,)`` pose per robot; raises ``KeyError`` for a robot not seen at :meth:`reset`."""
        out: dict[str, np.ndarray] = {}
        anchor_pose, anchor_odom = self._anchor_pose, self._anchor_odom
        for name, r in obs.robots.items():
            if name not in anchor_pose:
                raise KeyError(f"robot {name!r} was not in the observation given to reset()")
            if r.pose is not None:
                pose = np.array(r.pose, dtype=float)  # a copy: the anchor never aliases the observation
                pose[2] = wrap_angle(float(pose[2]))
                anchor_pose[name] = pose
                anchor_odom[name] = np.array(r.odometry, dtype=float)
                out[name] = pose.copy()
            else:
                inc = odometry_increment(anchor_odom[name], np.asarray(r.odometry, dtype=float))
                out[name] = compose_increment(anchor_pose[name], inc)
        return out


@dataclasses.dataclass
class EkfStats:
    """Counters of one robot's filter (for logs and contract reports)."""

    predictions: int = 0
    fused: int = 0
    rejected: int = 0
    stale: int = 0
    reinitialised: int = 0
    consecutive_rejections: int = 0
    last_mahalanobis2: float = float("nan")


@dataclasses.dataclass
class _Entry:
    t: float
    odom: np.ndarray  # (3,) odometry at t
    x: np.ndarray  # (3,) posterior at t
    P: np.ndarray  # (3, 3)


class _RobotEkf:
    def __init__(self, config: EkfConfig, t: float, x: np.ndarray, odom: np.ndarray) -> None:
        self.cfg = config
        c = config
        P0 = np.diag([c.initial_position_std**2, c.initial_position_std**2, c.initial_heading_std**2])
        self.history: collections.deque[_Entry] = collections.deque([_Entry(t, odom.copy(), x.copy(), P0)])
        self.R = np.diag([c.mocap_position_std**2, c.mocap_position_std**2, c.mocap_heading_std**2])
        self.last_pose_time = -math.inf
        self.stats = EkfStats()

    def _predict(self, x: np.ndarray, P: np.ndarray, inc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg
        th = x[2]
        ct, st = math.cos(th), math.sin(th)
        dx, dy, dth = inc
        x_new = compose_increment(x, inc)
        F = np.array([[1.0, 0.0, -st * dx - ct * dy], [0.0, 1.0, ct * dx - st * dy], [0.0, 0.0, 1.0]])
        G = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
        dist = math.hypot(dx, dy)
        s_tr = c.odom_translation_std * dist
        s_th = c.odom_rotation_std * abs(dth) + c.odom_heading_per_metre_std * dist
        Qu = np.diag([s_tr**2, s_tr**2, s_th**2])
        dt = max(dt, 0.0)
        Qt = np.diag([c.process_position_rate * dt, c.process_position_rate * dt, c.process_heading_rate * dt])
        P_new = F @ P @ F.T + G @ Qu @ G.T + Qt
        return x_new, 0.5 * (P_new + P_new.T)

    def predict_to(self, t: float, odom: np.ndarray) -> None:
        """Append the prediction to time ``t`` [s] from the odometry pose ``odom`` (3,) to the history."""
        last = self.history[-1]
        inc = odometry_increment(last.odom, odom)
        x, P = self._predict(last.x, last.P, inc, t - last.t)
        self.history.append(_Entry(t, odom.copy(), x, P))
        self.stats.predictions += 1
        while len(self.history) > 1 and self.history[-1].t - self.history[1].t >= self.cfg.history:
            self.history.popleft()

    def fuse(self, z: np.ndarray, pose_time: float) -> None:
        """Fuse the pose ``z`` (3,) taken at ``pose_time`` [s] (gated; odometry since then re-applied)."""
        if pose_time <= self.last_pose_time:
            return  # the same sample again (pose source slower than the estimator)
        entries = self.history
        idx = None
        for i in range(len(entries) - 1, -1, -1):
            if entries[i].t <= pose_time + 1e-9:
                idx = i
                break
        self.last_pose_time = pose_time
        if idx is None:
            self.stats.stale += 1  # older than the history: too late to fuse
            return
        e = entries[idx]
        nu = z - e.x
        nu[2] = wrap_angle(float(nu[2]))
        S = e.P + self.R
        S_inv = np.linalg.inv(S)
        d2 = float(nu @ S_inv @ nu)
        self.stats.last_mahalanobis2 = d2
        gate = self.cfg.gate_chi2
        if gate is not None and d2 > gate:
            self.stats.rejected += 1
            self.stats.consecutive_rejections += 1
            if self.stats.consecutive_rejections < self.cfg.max_consecutive_rejections:
                return
            # The filter has lost the robot (kidnapped, odometry jump): start over on the measurement.
            c = self.cfg
            e.x = z.copy()
            e.x[2] = wrap_angle(float(e.x[2]))
            e.P = np.diag([c.initial_position_std**2, c.initial_position_std**2, c.initial_heading_std**2])
            self.stats.reinitialised += 1
            self.stats.consecutive_rejections = 0
        else:
            K = e.P @ S_inv
            x = e.x + K @ nu
            x[2] = wrap_angle(float(x[2]))
            I_KH = np.eye(3) - K
            P = I_KH @ e.P @ I_KH.T + K @ self.R @ K.T  # Joseph form: stays symmetric positive definite
            e.x, e.P = x, 0.5 * (P + P.T)
            self.stats.fused += 1
            self.stats.consecutive_rejections = 0
        for j in range(idx + 1, len(entries)):
            prev, cur = entries[j - 1], entries[j]
            cur.x, cur.P = self._predict(prev.x, prev.P, odometry_increment(prev.odom, cur.odom), cur.t - prev.t)


class EkfEstimator:
    """EKF per robot on (x, y, θ): odometry-increment prediction, mocap update, χ² outlier gate.

    Args:
        config: noise model and gate (:class:`EkfConfig`).
    """

    def __init__(self, config: EkfConfig | None = None) -> None:
        self.config = config if config is not None else EkfConfig()
        self._filters: dict[str, _RobotEkf] = {}

    def reset(self, obs: Observation) -> None:
        """Initialise each robot on its pose (or on its odometry while it has none)."""
        self._filters.clear()
        for name, r in obs.robots.items():
            odom = np.asarray(r.odometry, dtype=float)
            x0 = np.asarray(r.pose, dtype=float).copy() if r.pose is not None else odom.copy()
            x0[2] = wrap_angle(float(x0[2]))
            f = _RobotEkf(self.config, obs.t, x0, odom)
            if r.pose is not None:
                f.last_pose_time = r.pose_time
            self._filters[name] = f

    def update(self, obs: Observation) -> Mapping[str, np.ndarray]:
        """Predict every robot to ``obs.t`` with its odometry, then fuse its pose sample if new.

        Returns the ``(3,)`` posterior mean per robot. Raises ``KeyError`` for a robot unseen at reset.
        """
        out: dict[str, np.ndarray] = {}
        for name, r in obs.robots.items():
            f = self._filters.get(name)
            if f is None:
                raise KeyError(f"robot {name!r} was not in the observation given to reset()")
            if obs.t > f.history[-1].t or not np.array_equal(f.history[-1].odom, r.odometry):
                f.predict_to(max(obs.t, f.history[-1].t), np.asarray(r.odometry, dtype=float))
            if r.pose is not None:
                f.fuse(np.asarray(r.pose, dtype=float), float(r.pose_time))
            out[name] = f.history[-1].x.copy()
        return out

    def covariance(self, name: str) -> np.ndarray:
        """Current ``(3, 3)`` covariance of robot ``name`` (x [m], y [m], θ [rad])."""
        return self._filter(name).history[-1].P.copy()

    def stats(self, name: str) -> EkfStats:
        """Counters (fused, rejected, stale, re-initialised) of robot ``name``."""
        return dataclasses.replace(self._filter(name).stats)

    def _filter(self, name: str) -> _RobotEkf:
        try:
            return self._filters[name]
        except KeyError:
            raise KeyError(f"unknown robot {name!r} (known: {sorted(self._filters)})") from None


def make_estimator(kind: str, *, config: EkfConfig | None = None) -> Estimator:
    """The estimator named ``kind``: ``"passthrough"`` or ``"ekf"`` (with ``config``, default EkfConfig()).

    Raises:
        ConfigError: an unknown ``kind``, or a ``config`` given for ``"passthrough"``.
    """
    if kind == "passthrough":
        if config is not None:
            raise ConfigError("the 'passthrough' estimator takes no config")
        return PassthroughEstimator()
    if kind == "ekf":
        return EkfEstimator(config)
    raise ConfigError(f"unknown estimator kind {kind!r} (expected 'passthrough' or 'ekf')")
