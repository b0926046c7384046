"""Radio loss with firmware that has no command timeout; odometry over many turns; odometry reset at connect.

Lock-step emulation (deterministic): the emulated firmware keeps its last set-points when nothing reaches it,
as the real one does, so these tests show what the driver can and cannot guarantee.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.emulators import EmulatedLab, emulated_lab
from hiercon_mj.drivers.lab import LabConfig, LabRobotConfig, RadioConfig
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.drivers.safety import SafetyConfig, SafetyStopError
from hiercon_mj.planning.workspace import grid_workspace

WS = grid_workspace(4, 4)  # 1 m × 1 m
START = {"r1": (0.5, 0.5, 0.0)}


def _lab(radio: RadioConfig | None = None, **safety: float) -> EmulatedLab:
    cfg = LabConfig(
        safety=SafetyConfig(**({"loop_timeout": 2.0, "mocap_timeout": 0.5, "link_timeout": 0.3} | safety)),
        radio=radio or RadioConfig(),
    )
    return emulated_lab(MujocoDriver(WS, ["r1"]), workspace=WS, config=cfg, lockstep=True)


def _drive(lab: EmulatedLab, seconds: float, speeds: WheelSpeeds, dt: float = 0.02) -> None:
    d = lab.driver
    t_end = d.time + seconds
    while d.time < t_end:
        d.observe()
        d.command({"r1": speeds})
        d.wait_until(d.time + dt)


def test_unreachable_robot_keeps_driving_and_is_reported_as_possibly_moving() -> None:
    lab = _lab()
    d = lab.driver
    with d:
        d.reset(poses=START, seed=0)
        _drive(lab, 0.5, WheelSpeeds(0.05, 0.05))
        assert d.possibly_moving() == ["r1"] and not d.link_stats("r1").holding_zero
        lab.base_station.unreachable.add(3001)
        with pytest.raises(SafetyStopError, match="MAY STILL BE MOVING"):
            _drive(lab, 1.0, WheelSpeeds(0.05, 0.05))
        # the firmware has no timeout: it is still running its last set-points, 0.05 m/s
        assert lab.base_station.speed_bytes(3001) == (0x80 | 10, 0x80 | 10)
        x0 = lab.plant.true_pose("r1")[0]
        d.pause(0.2)
        assert lab.plant.true_pose("r1")[0] - x0 == pytest.approx(0.05 * 0.2, rel=0.1)
        st = d.link_stats("r1")
        assert st.may_be_moving and st.holding_zero and st.confirmed_speeds == pytest.approx((0.05, 0.05))
        assert d.possibly_moving() == ["r1"]
        # the link comes back: the very first packet that gets through is a zero command
        lab.base_station.unreachable.discard(3001)
        d.pause(0.02)
        assert lab.base_station.speed_bytes(3001) == (0x80, 0x80)
        assert d.possibly_moving() == [] and d.link_stats("r1").confirmed_speeds == (0.0, 0.0)


def test_zero_is_held_after_consecutive_failures_even_before_the_watchdog() -> None:
    lab = _lab(link_timeout=5.0)  # watchdog far away: only the radio's own policy acts
    d = lab.driver
    with d:
        d.reset(poses=START, seed=0)
        _drive(lab, 0.3, WheelSpeeds(0.1, 0.1))
        lab.base_station.ack_loss.add(3001)  # payloads delivered, acks lost
        _drive(lab, 0.1, WheelSpeeds(0.1, 0.1))
        # after 5 unacknowledged packets (20 ms) zero speeds go out instead of the latched command
        assert d.link_stats("r1").holding_zero
        assert lab.base_station.speed_bytes(3001) == (0x80, 0x80)
        assert d.possibly_moving() == ["r1"]  # nothing acknowledged the zero yet
        lab.base_station.ack_loss.discard(3001)
        _drive(lab, 0.1, WheelSpeeds(0.1, 0.1))
        assert not d.link_stats("r1").holding_zero
        assert lab.base_station.speed_bytes(3001) == (0x80 | 20, 0x80 | 20)  # resumed


def test_without_the_hold_an_ack_loss_leaves_the_robot_driving() -> None:
    lab = _lab(RadioConfig(hold_zero_after=0), link_timeout=5.0)
    d = lab.driver
    with d:
        d.reset(poses=START, seed=0)
        _drive(lab, 0.3, WheelSpeeds(0.1, 0.1))
        lab.base_station.ack_loss.add(3001)
        _drive(lab, 0.1, WheelSpeeds(0.1, 0.1))
        assert lab.base_station.speed_bytes(3001) == (0x80 | 20, 0x80 | 20)


@pytest.mark.slow
def test_odometry_heading_stays_right_past_nine_turns() -> None:
    """Spinning on the spot for > 57.2 rad: the int16 θ · 573 wraps, the unwrapped heading does not jump."""
    lab = _lab(mocap_timeout=10.0)
    d = lab.driver
    with d:
        d.reset(poses=START, seed=0)
        errs = []
        for _ in range(45):  # 45 × 0.1 s at ≈ 27 rad/s: ≈ 120 rad
            _drive(lab, 0.1, WheelSpeeds(-0.55, 0.55))
            obs = d.observe()
            truth = lab.plant.true_pose("r1")[2]
            errs.append(abs(math.remainder(obs.robots["r1"].odometry[2] - truth, math.tau)))
        # firmware wheel distance 39.5 mm vs the model's 40: 1.3 % heading drift, and no 1.28 rad step
        assert max(np.diff(errs)) < 0.2
        theta = d.robot_state("r1").odometry_pose[2]
        assert theta > 65536 / 573  # past the whole int16 range
        assert errs[-1] < 0.03 * theta


@pytest.mark.slow
def test_reset_resets_the_on_board_odometry() -> None:
    lab = _lab()
    with lab.driver as d:
        d.reset(poses=START, seed=0)
        assert lab.base_station.odometry_resets[3001] >= 1
        assert d.robot_state("r1").odometry_pose == pytest.approx((0.0, 0.0, 0.0), abs=2e-3)
    lab2 = _lab(RadioConfig(reset_odometry=False))
    with lab2.driver as d:
        d.reset(poses=START, seed=0)
        assert lab2.base_station.odometry_resets[3001] == 0


def test_robots_found_by_rigid_body_name() -> None:
    cfg = LabConfig(robots=(LabRobotConfig("r1", 3001, rigid_body_name="Elisa_3001"),))
    lab = emulated_lab(MujocoDriver(WS, ["r1"]), workspace=WS, config=cfg, lockstep=True, natnet_version=(4, 2))
    with lab.driver as d:
        obs = d.reset(poses=START, seed=0)
        assert obs.robots["r1"].pose == pytest.approx(START["r1"], abs=1e-3)
        assert d.mocap.rigid_body_id("r1") == 100  # the emulator's id for a robot given by name
    with pytest.raises(ValueError, match="rigid_body_name"):
        LabRobotConfig("r1", 3001)


@pytest.mark.slow
def test_random_packet_loss_is_counted_and_ridden_out() -> None:
    lab = _lab()
    lab.base_station.loss_rate = 0.1
    d = lab.driver
    with d:
        d.reset(poses=START, seed=0)
        _drive(lab, 2.0, WheelSpeeds(0.05, 0.05))
        s = d.link_stats("r1")
        assert s.sent > 400 and s.failed / s.sent == pytest.approx(0.1, abs=0.03)  # status 2 = lost
        assert s.acked + s.failed + s.no_ack + s.empty_acks == s.sent
        assert d.safety_events == []
        assert lab.plant.true_pose("r1")[0] - START["r1"][0] == pytest.approx(0.1, abs=0.02)
