"""Estimators: passthrough dead reckoning by hand; EKF convergence, dropouts, outliers, latency."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hiercon_mj.drivers.base import Observation, RobotObservation
from hiercon_mj.drivers.estimator import (
    EkfConfig,
    EkfEstimator,
    Estimator,
    PassthroughEstimator,
    compose_increment,
    make_estimator,
    odometry_increment,
)
from hiercon_mj.errors import ConfigError

DT = 0.02  # 50 Hz, the thesis's estimator rate


def obs(t: float, pose: np.ndarray | None, odom: np.ndarray, pose_time: float | None = None) -> Observation:
    r = RobotObservation(
        None if pose is None else np.asarray(pose, float), t if pose_time is None else pose_time,
        np.asarray(odom, float), np.zeros(2), {"link": True, "pose": pose is not None},
    )  # fmt: skip
    return Observation(t, {"r": r})


def arc(t: float, v: float = 0.1, w: float = 0.5) -> np.ndarray:
    """Exact unicycle pose on an arc from (0, 0, 0)."""
    return np.array([v / w * math.sin(w * t), v / w * (1 - math.cos(w * t)), w * t])


def test_increment_compose_by_hand() -> None:
    inc = odometry_increment(np.array([1.0, 1.0, math.pi / 2]), np.array([1.0, 1.5, math.pi]))
    assert inc == pytest.approx((0.5, 0.0, math.pi / 2))  # 0.5 m forward in the earlier frame, 90° left
    assert compose_increment(np.array([0.0, 0.0, 0.0]), inc) == pytest.approx((0.5, 0.0, math.pi / 2))


def test_passthrough_dead_reckons_by_hand() -> None:
    est = PassthroughEstimator()
    assert isinstance(est, Estimator)
    est.reset(obs(0.0, [1.0, 2.0, math.pi / 2], [0.0, 0.0, 0.0]))
    # mocap gone; odometry (its own frame, heading 0) says 0.1 m forward: in the pose's frame that is +y
    out = est.update(obs(0.1, None, [0.1, 0.0, 0.0]))["r"]
    assert out == pytest.approx((1.0, 2.1, math.pi / 2))
    # a valid pose re-anchors
    out = est.update(obs(0.2, [3.0, 3.0, 0.0], [0.2, 0.0, 0.0]))["r"]
    assert out == pytest.approx((3.0, 3.0, 0.0))
    out = est.update(obs(0.3, None, [0.2, 0.05, 0.0]))["r"]
    assert out == pytest.approx((3.0, 3.05, 0.0))
    with pytest.raises(KeyError, match="reset"):
        est.update(Observation(0.4, {"other": obs(0.4, None, [0, 0, 0]).robots["r"]}))


def test_ekf_static_covariance_matches_riccati() -> None:
    """Robot at rest, mocap every step: the position variance converges to the scalar Riccati root."""
    cfg = EkfConfig()
    est = EkfEstimator(cfg)
    est.reset(obs(0.0, [0.2, 0.3, 0.1], [0.0, 0.0, 0.0]))
    for k in range(1, 400):
        est.update(obs(k * DT, [0.2, 0.3, 0.1], [0.0, 0.0, 0.0]))
    Q, R = cfg.process_position_rate * DT, cfg.mocap_position_std**2
    p_inf = (-Q + math.sqrt(Q * Q + 4 * Q * R)) / 2  # P = (P + Q) R / (P + Q + R)
    P = est.covariance("r")
    assert P[0, 0] == pytest.approx(p_inf, rel=1e-6) and P[1, 1] == pytest.approx(p_inf, rel=1e-6)
    Qh, Rh = cfg.process_heading_rate * DT, cfg.mocap_heading_std**2
    assert P[2, 2] == pytest.approx((-Qh + math.sqrt(Qh * Qh + 4 * Qh * Rh)) / 2, rel=1e-6)


def test_ekf_converges_from_a_wrong_start() -> None:
    rng = np.random.default_rng(1)
    cfg = EkfConfig(mocap_position_std=0.003, mocap_heading_std=0.02)
    est = EkfEstimator(cfg)
    # no pose at reset: the filter starts on odometry, which is 1.5 cm / 0.05 rad off the truth
    odom_offset = np.array([0.015, -0.01, 0.05])
    est.reset(obs(0.0, None, arc(0.0) + odom_offset))
    errs = []
    for k in range(1, 150):
        t = k * DT
        truth = arc(t)
        odom = compose_increment(arc(0.0) + odom_offset, odometry_increment(arc(0.0), truth))
        z = truth + rng.normal(0, [0.003, 0.003, 0.02]) if k > 5 else None  # mocap from step 6 on
        e = est.update(obs(t, z, odom))["r"]
        errs.append(np.hypot(*(e[:2] - truth[:2])))
    assert min(errs[:5]) > 0.015  # started wrong (dead reckoning keeps the offset)
    assert max(errs[-50:]) < 0.004  # within ~1.3 σ of the mocap noise at the end
    assert est.stats("r").rejected == 0


def test_ekf_dropout_grows_covariance_then_recovers() -> None:
    est = EkfEstimator()
    est.reset(obs(0.0, arc(0.0), arc(0.0)))
    traces = []
    for k in range(1, 101):
        t = k * DT
        seen = not (30 <= k < 80)  # one second without mocap
        e = est.update(obs(t, arc(t) if seen else None, arc(t)))["r"]
        traces.append(np.trace(est.covariance("r")))
        if not seen:
            assert e == pytest.approx(arc(t), abs=1e-9)  # perfect odometry: dead reckoning is exact
    during = traces[29:79]
    assert all(b > a for a, b in itertools.pairwise(during))  # grows every step
    assert during[-1] > 5 * traces[28]
    assert traces[-1] < 0.2 * during[-1]  # mocap back: shrinks again


def test_ekf_rejects_an_outlier() -> None:
    est = EkfEstimator()
    est.reset(obs(0.0, [0.5, 0.5, 0.0], [0.0, 0.0, 0.0]))
    for k in range(1, 20):
        est.update(obs(k * DT, [0.5, 0.5, 0.0], [0.0, 0.0, 0.0]))
    before = est.update(obs(20 * DT, [0.5, 0.5, 0.0], [0.0, 0.0, 0.0]))["r"].copy()
    after = est.update(obs(21 * DT, [0.8, 0.5, 0.0], [0.0, 0.0, 0.0]))["r"]  # a 30 cm jump (marker swap)
    assert np.hypot(*(after[:2] - before[:2])) < 1e-6
    s = est.stats("r")
    assert s.rejected == 1 and s.last_mahalanobis2 > EkfConfig().gate_chi2
    # without the gate the same sample drags the estimate
    ungated = EkfEstimator(EkfConfig(gate_chi2=None))
    ungated.reset(obs(0.0, [0.5, 0.5, 0.0], [0.0, 0.0, 0.0]))
    for k in range(1, 21):
        ungated.update(obs(k * DT, [0.5, 0.5, 0.0], [0.0, 0.0, 0.0]))
    assert ungated.update(obs(21 * DT, [0.8, 0.5, 0.0], [0.0, 0.0, 0.0]))["r"][0] > 0.55


def test_ekf_reinitialises_when_the_robot_was_moved() -> None:
    cfg = EkfConfig(max_consecutive_rejections=5)
    est = EkfEstimator(cfg)
    est.reset(obs(0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    for k in range(1, 6):
        e = est.update(obs(k * DT, [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]))["r"]
    assert e == pytest.approx((1.0, 1.0, 0.0)) and est.stats("r").reinitialised == 1


def test_ekf_fuses_late_samples_at_their_time() -> None:
    """Mocap 40 ms late while moving at 0.1 m/s: fusing at pose_time removes the 4 mm lag."""
    lag = 0.04
    est = EkfEstimator(EkfConfig(mocap_position_std=0.0005))
    naive = EkfEstimator(EkfConfig(mocap_position_std=0.0005))
    est.reset(obs(0.0, arc(0.0), arc(0.0)))
    naive.reset(obs(0.0, arc(0.0), arc(0.0)))
    for k in range(1, 150):
        t = k * DT
        odom = arc(t * 0.95)  # odometry misses 5 % of the motion: mocap must correct it
        z = arc(max(0.0, t - lag))
        e = est.update(obs(t, z, odom, pose_time=t - lag))["r"]
        n = naive.update(obs(t, z, odom, pose_time=t))["r"]
    truth = arc(t)
    assert np.hypot(*(n[:2] - truth[:2])) > 0.003
    assert np.hypot(*(e[:2] - truth[:2])) < 0.001


def test_make_estimator() -> None:
    assert isinstance(make_estimator("passthrough"), PassthroughEstimator)
    assert isinstance(make_estimator("ekf", config=EkfConfig()), EkfEstimator)
    with pytest.raises(ConfigError, match="kalman"):
        make_estimator("kalman")
    with pytest.raises(ValueError, match="mocap_position_std"):
        EkfConfig(mocap_position_std=0.0)


def test_ekf_on_the_mujoco_pose_source() -> None:
    """In simulation, against the MuJoCo driver's noisy, dropping pose source and its odometry."""
    from hiercon_mj.drivers.base import WheelSpeeds
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.sim.knobs import RobotKnobs

    knobs = RobotKnobs(pose_noise=0.004, pose_heading_noise=0.03, pose_dropout=0.3, odometry_noise=0.02)
    sim = MujocoDriver(grid_workspace(2, 2), ["r"], knobs={"r": knobs})
    o = sim.reset(poses={"r": (0.15, 0.15, 0.0)}, seed=3)
    est = EkfEstimator(EkfConfig(mocap_position_std=0.004, mocap_heading_std=0.03))
    est.reset(o)
    sim.command({"r": WheelSpeeds(0.08, 0.1)})
    raw_err, ekf_err = [], []
    for k in range(1, 151):
        sim.wait_until(k * DT)
        o = sim.observe()
        e = est.update(o)["r"]
        truth = sim.true_pose("r")
        ekf_err.append(np.hypot(*(e[:2] - truth[:2])))
        if o.robots["r"].pose is not None:
            raw_err.append(np.hypot(*(o.robots["r"].pose[:2] - truth[:2])))
    sim.close()
    rms = lambda a: float(np.sqrt(np.mean(np.square(a[25:]))))  # noqa: E731
    assert rms(ekf_err) < 0.8 * rms(raw_err)  # the filter beats the raw pose source
    assert max(ekf_err) < 0.02


def test_ekf_is_consistent_when_its_noise_model_is_true() -> None:
    """Monte Carlo NEES: with odometry and mocap noise drawn from the filter's own model, the average
    normalised estimation error squared is the state dimension (3) — neither over- nor under-confident."""
    cfg = EkfConfig(process_position_rate=1e-12, process_heading_rate=1e-12, gate_chi2=None)
    rng = np.random.default_rng(7)
    nees = []
    for _ in range(40):
        est = EkfEstimator(cfg)
        x0 = arc(0.0)
        start = x0 + rng.normal(0, [cfg.initial_position_std, cfg.initial_position_std, cfg.initial_heading_std])
        odo = start.copy()
        est.reset(obs(0.0, None, odo))  # starts on odometry = truth + initial error drawn from P0
        for k in range(1, 101):
            t = k * DT
            inc = odometry_increment(arc(t - DT), arc(t))
            dist = math.hypot(inc[0], inc[1])
            s_tr = cfg.odom_translation_std * dist
            s_th = cfg.odom_rotation_std * abs(inc[2]) + cfg.odom_heading_per_metre_std * dist
            odo = compose_increment(odo, inc + rng.normal(0, [s_tr, s_tr, s_th]))
            z = None
            if k % 5 == 0:  # mocap at 10 Hz, so prediction and update both matter
                z = arc(t) + rng.normal(0, [cfg.mocap_position_std, cfg.mocap_position_std, cfg.mocap_heading_std])
            e = est.update(obs(t, z, odo))["r"]
            err = e - arc(t)
            err[2] = math.remainder(err[2], 2 * math.pi)
            nees.append(float(err @ np.linalg.solve(est.covariance("r"), err)))
    mean = float(np.mean(nees))
    # 4000 samples (correlated in time): the mean of χ²(3) is 3; allow ±15 %
    assert 2.55 < mean < 3.45, mean
