"""LabDriver end to end over the emulated base station and the loopback NatNet server, MuJoCo behind.

Real code paths: command packets encoded, written through pyusb's call signature, decoded by the
emulator into the simulated robots' set-points; reply packets built from the simulated state and decoded
by the transfer thread; NatNet frames over UDP on 127.0.0.1 parsed by the client.
"""

from __future__ import annotations

import logging
import time
from types import SimpleNamespace

import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.emulators import EmulatedLab, emulated_lab
from hiercon_mj.drivers.lab import LabConfig, RadioConfig
from hiercon_mj.drivers.mujoco import MujocoDriver
from hiercon_mj.drivers.safety import SafetyConfig, SafetyStopError
from hiercon_mj.errors import DriverError
from hiercon_mj.planning.workspace import grid_workspace

WS = grid_workspace(2, 2)  # 0.5 m × 0.5 m
START = {"r1": (0.1, 0.1, 0.0), "r2": (0.375, 0.375, np.pi / 2)}
# the decode test's watchdog limits when threaded [s] (threads on a 2-core machine at load 14 stalled past
# 1 s): data this fresh is what the driver then promises, and what its checks allow
THREADED_LIMIT = 3.0


def make_lab(**kw: object) -> EmulatedLab:
    """Lock-step emulation unless ``lockstep=False`` (threads on the wall clock, as in the lab)."""
    kw.setdefault("lockstep", True)
    # threads on the wall clock of a loaded machine can stall a few 100 ms: the code-path tests give the
    # watchdog 1 s there (its own timing is tested with explicit limits)
    limit = 0.3 if kw["lockstep"] else 1.0
    safety = kw.pop("safety", SafetyConfig(loop_timeout=1.0, mocap_timeout=limit, link_timeout=limit))
    # On the wall clock a loaded 2-core machine can delay the mocap thread past the default 50 ms pose
    # timeout; the threaded tests are about the code paths, so they allow 0.5 s unless told otherwise.
    pose_timeout = kw.pop("pose_timeout", 0.05 if kw["lockstep"] else 0.5)
    cfg = LabConfig(safety=safety, startup_timeout=kw.pop("startup_timeout", 3.0), pose_timeout=pose_timeout)
    return emulated_lab(MujocoDriver(WS, ["r1", "r2"]), workspace=WS, config=cfg, **kw)


MODES = [pytest.param(True, id="lockstep"), pytest.param(False, id="threaded")]


def run_loop(lab: EmulatedLab, duration: float, speeds: dict[str, WheelSpeeds], dt: float = 0.02) -> None:
    d = lab.driver
    t = d.time
    while d.time < t + duration:
        d.observe()
        d.command(speeds)
        d.wait_until(d.time + dt)


class _TruthAtSource:
    """Records, each time the emulated devices read the plant for a mocap frame (``plant.observation``) or an
    odometry packet (``plant.firmware_odometry``), the wall time and the robots' true poses: what the data
    the driver decodes was made from. A threaded check compares the driver's value with the truth *of the
    data it received* (a record within the watchdog's limit: the freshness the code promises), not with the
    truth now, which on a loaded machine runs ahead of the newest sample by however long the threads
    stalled (the former flake: odometry 0.195 m vs 0.2007 ± 0.005 m now)."""

    def __init__(self, lab: EmulatedLab) -> None:
        self.frames: list[tuple[float, dict[str, np.ndarray]]] = []
        self.packets: dict[str, list[tuple[float, np.ndarray]]] = {n: [] for n in START}
        plant = lab.plant
        observation, firmware_odometry = plant.observation, plant.firmware_odometry

        def obs():
            out = observation()
            self.frames.append((time.monotonic(), {n: np.array(plant.true_pose(n)) for n in START}))
            return out

        def odom(name: str):
            out = firmware_odometry(name)
            self.packets[name].append((time.monotonic(), np.array(plant.true_pose(name))))
            return out

        plant.observation, plant.firmware_odometry = obs, odom  # type: ignore[method-assign]

    @staticmethod
    def nearest(records: list[tuple[float, np.ndarray]], value: np.ndarray, within: float, *,
                heading: bool = False) -> float:
        """Least distance from ``value`` to the truths recorded in the last ``within`` s: L∞ of (x, y) [m], or
        of the wrapped heading [rad] with ``heading``."""
        now = time.monotonic()
        recent = [p for t, p in records if now - t <= within]
        assert recent, f"no source record in the last {within} s"
        if heading:
            return min(abs(float(np.angle(np.exp(1j * (value[2] - p[2]))))) for p in recent)
        return min(float(np.max(np.abs(np.asarray(value)[:2] - p[:2]))) for p in recent)

    def frame_truths(self, name: str) -> list[tuple[float, np.ndarray]]:
        return [(t, poses[name]) for t, poses in self.frames]


def _is_a_recent_slope(hist: list[tuple[float, int, int]], speeds: np.ndarray, window: float) -> bool:
    """Whether ``speeds`` (left, right) [m/s] is the least-squares slope of the wheel distances [mm] over the
    ``window`` [s] that ends at one of the last 20 samples of ``hist`` (receive time, left, right)."""
    for j in range(len(hist) - 1, max(0, len(hist) - 21), -1):
        pts = np.array([h for h in hist[: j + 1] if hist[j][0] - h[0] <= window], dtype=float)
        if len(pts) < 2:
            pts = np.array(hist[j - 1 : j + 1], dtype=float)
        if len(pts) < 2 or np.ptp(pts[:, 0]) == 0:
            continue
        slope = [np.polyfit(pts[:, 0], pts[:, k], 1)[0] / 1000.0 for k in (1, 2)]
        if np.allclose(slope, speeds, rtol=0, atol=1e-9):
            return True
    return False


@pytest.mark.parametrize("lockstep", MODES)
def test_robots_move_as_commanded_and_everything_decodes(lockstep: bool) -> None:
    limits = {} if lockstep else {"safety": SafetyConfig(loop_timeout=THREADED_LIMIT, mocap_timeout=THREADED_LIMIT,
                                                          link_timeout=THREADED_LIMIT)}
    lab = make_lab(lockstep=lockstep, **limits)
    src = _TruthAtSource(lab)
    d = lab.driver
    with d:
        obs = d.reset(poses=START, seed=0)
        assert obs.robots["r1"].pose == pytest.approx(START["r1"], abs=1e-3)
        assert obs.robots["r2"].odometry == pytest.approx(START["r2"], abs=1e-9)  # anchored at the start
        run_loop(lab, 1.0, {"r1": WheelSpeeds(0.1, 0.1), "r2": WheelSpeeds(-0.05, 0.05)})
        d.pause(0.05)
        obs = d.observe()
        r1, r2 = obs.robots["r1"], obs.robots["r2"]
        truth = lab.plant.true_pose("r1")
        assert 0.07 < truth[0] - 0.1 < 0.11  # ~0.1 m/s for ~1.05 s, minus the start transient
        # Measured here: mocap error 1e-4 m lock-step / 1.3e-3 m threaded (the sample is up to one mocap
        # period old: 1 mm at 0.1 m/s, plus thread jitter); odometry 1.8e-3 m (mm/decidegree packet
        # resolution, start transient); wheel speed 0 lock-step / up to 0.011 m/s threaded (least squares
        # over mm-quantized distances stamped on a jittery clock). Threaded tolerances ~2-4x those.
        pose_tol, speed_tol = 5e-4, 1e-3  # lock-step (the threaded checks below judge the data received)
        if lockstep:  # one virtual clock: the newest sample is of now
            assert r1.pose == pytest.approx(truth, abs=pose_tol)  # mocap over UDP ≈ simulation
            assert r1.odometry == pytest.approx(truth, abs=5e-3)  # odometry packet 7 decoded + anchored
        else:  # threads: the truth the newest frame / packet was made from, within the watchdog's 1 s
            assert src.nearest(src.frame_truths("r1"), r1.pose, THREADED_LIMIT) < 1e-3  # mocap over UDP ≈ sim
            assert src.nearest(src.packets["r1"], r1.odometry, THREADED_LIMIT) < 5e-3  # packet 7 decoded, anchored
            assert abs(r1.pose[2] - truth[2]) < 0.05  # heading: straight ahead
        if lockstep:
            assert r1.wheel_speeds == pytest.approx([0.1, 0.1], abs=speed_tol)  # from packet 7's wheel distances
        else:  # the promise: the least-squares slope of packet 7's wheel distances over their receive times
            # in the last `speed_window` (its accuracy is the clock's jitter): recomputed with np.polyfit from
            # the radio's history, which may have grown since the observation (so: some recent end point)
            assert _is_a_recent_slope(d.radio.odometry_history(d.robots["r1"].address), r1.wheel_speeds,
                                      d.config.radio.speed_window), r1.wheel_speeds
        assert r2.pose[:2] == pytest.approx(START["r2"][:2], abs=0.005)  # turning on the spot
        assert r1.health == {"link": True, "pose": True, "battery": True, "safety": True}
        assert r1.battery == pytest.approx((900 - 780) / 154)
        stats = d.link_stats("r1")
        assert stats.ack_ratio == 1.0 and set(stats.packets) == {3, 4, 5, 6, 7}
        assert lab.plant.last_command("r1") == WheelSpeeds(0.1, 0.1)  # decoded from the packet bytes
        writes = list(d.radio.write_times)[1:]
        gaps = np.diff(writes)
        assert gaps.min() >= 0.004 - 1e-9  # the ≥ 4 ms cadence (at most 250 Hz) ...
        # ... and, on the virtual clock, that rate (threads on a loaded machine write when they get a core:
        # every reply packet 3..7 seen above needs only 5 exchanges)
        assert len(writes) > (150 if lockstep else 5), len(writes)
        if lockstep:  # the device's own view on the shared virtual clock (threads add OS jitter to it)
            assert lab.base_station.min_write_interval() >= 0.004 - 1e-9
        assert lab.base_station.duplicates == 0  # the rolling payload id made every packet new
        # odometry heading of the robot turning on the spot, compared at rest (while it turns at 2.5 rad/s
        # the packet's age alone, one radio period plus thread jitter under load, is worth 0.01-0.05 rad):
        # the firmware's wheel distance (39.5 mm) vs the model's 40 mm over ~2.6 rad: up to 0.033 rad
        run_loop(lab, 0.3, {"r1": WheelSpeeds(0.0, 0.0), "r2": WheelSpeeds(0.0, 0.0)})
        d.pause(0.05)
        r2 = d.observe().robots["r2"]
        truth2 = lab.plant.true_pose("r2")[2]
        turned = (truth2 - START["r2"][2]) % (2 * np.pi)  # counter-clockwise, ~2.6 rad
        assert 1.5 < turned < 4.0
        if lockstep:
            assert abs(np.angle(np.exp(1j * (r2.odometry[2] - truth2)))) < 0.05
        else:  # the packet the driver decoded may predate the stop on a loaded machine: its own truth
            assert src.nearest(src.packets["r2"], r2.odometry, THREADED_LIMIT, heading=True) < 0.05
    assert lab.plant.last_command("r1") == WheelSpeeds(0.0, 0.0)  # close() stopped them
    assert d.safety_events == []


def _expect_stop(lab: EmulatedLab, kind: str, speeds: dict[str, WheelSpeeds], timeout: float = 3.0) -> str:
    with pytest.raises(SafetyStopError) as info:
        run_loop(lab, timeout, speeds)
    ev = lab.driver.watchdog.tripped
    assert ev is not None and ev.kind == kind and str(info.value) == f"safety stop: {ev.message}"
    lab.driver.pause(0.3)  # robots decelerate
    for n in ("r1", "r2"):
        assert lab.plant.last_command(n) == WheelSpeeds(0.0, 0.0)
        assert np.abs(lab.plant.driver.true_wheel_speeds(n)).max() < 0.01
    return ev.message


@pytest.mark.parametrize("lockstep", MODES)
@pytest.mark.slow
def test_mocap_silence_stops_the_robots(lockstep: bool, caplog: pytest.LogCaptureFixture) -> None:
    lab = make_lab(lockstep=lockstep)
    with lab.driver as d, caplog.at_level(logging.ERROR, logger="hiercon_mj.lab"):
        d.reset(poses=START)
        run_loop(lab, 0.2, {"r1": WheelSpeeds(0.1, 0.1)})
        lab.natnet.pause()
        msg = _expect_stop(lab, "mocap", {"r1": WheelSpeeds(0.1, 0.1)})
        assert "mocap lost robot r1 (address 3001, rigid body 1)" in msg
        assert any("safety stop (mocap)" in r.getMessage() for r in caplog.records)  # the log says why


def test_robot_hidden_from_mocap_is_reported_then_stopped() -> None:
    lab = make_lab()
    with lab.driver as d:
        d.reset(poses=START)
        lab.natnet.hidden.add("r2")  # tracking-valid flag cleared in the frames
        d.pause(0.1)
        assert d.observe().robots["r2"].pose is None and d.observe().robots["r1"].pose is not None
        assert "robot r2" in _expect_stop(lab, "mocap", {})


def _logged_stop(caplog: pytest.LogCaptureFixture, kind: str, words: str) -> bool:
    """Whether the lab log has the safety-stop line of ``kind`` and it contains ``words``."""
    return any(f"safety stop ({kind})" in r.getMessage() and words in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("lockstep", MODES)
def test_radio_without_acks_stops_the_robots(lockstep: bool, caplog: pytest.LogCaptureFixture) -> None:
    lab = make_lab(lockstep=lockstep)
    with lab.driver as d, caplog.at_level(logging.ERROR, logger="hiercon_mj.lab"):
        d.reset(poses=START)
        run_loop(lab, 0.2, {"r1": WheelSpeeds(0.1, 0.1)})
        lab.base_station.ack_loss.add(3002)
        msg = _expect_stop(lab, "radio", {"r1": WheelSpeeds(0.1, 0.1)})
        assert "robot r2 (address 3002, rigid body 2) not answering the radio" in msg
        assert d.link_stats("r2").no_ack > 0
        assert _logged_stop(caplog, "radio", "address 3002")  # the log says why


@pytest.mark.slow
def test_stalled_loop_stops_the_robots(caplog: pytest.LogCaptureFixture) -> None:
    lab = make_lab(safety=SafetyConfig(loop_timeout=0.3, mocap_timeout=0.5, link_timeout=0.5), lockstep=False)
    with lab.driver as d, caplog.at_level(logging.ERROR, logger="hiercon_mj.lab"):
        d.reset(poses=START)
        d.command({"r1": WheelSpeeds(0.2, 0.2)})
        x0 = lab.plant.true_pose("r1")[0]
        time.sleep(1.0)  # the control loop hangs (a long solve, a debugger...)
        ev = d.watchdog.tripped
        assert ev is not None and ev.kind == "loop" and "control loop stalled" in ev.message
        assert lab.plant.last_command("r1") == WheelSpeeds(0.0, 0.0)
        assert lab.plant.true_pose("r1")[0] - x0 < 0.2 * 0.5  # stopped well before the second was over
        with pytest.raises(SafetyStopError, match="stalled"):
            d.command({"r1": WheelSpeeds(0.2, 0.2)})
        assert _logged_stop(caplog, "loop", "control loop stalled")  # the log says why


def test_leaving_the_workspace_stops_the_robots() -> None:
    lab = make_lab()
    with lab.driver as d:
        d.reset(poses={"r1": (0.45, 0.1, 0.0), "r2": START["r2"]})
        msg = _expect_stop(lab, "workspace", {"r1": WheelSpeeds(0.3, 0.3)})
        assert "robot r1" in msg and "left the workspace" in msg


def test_fatal_contract_breach_stops_the_robots() -> None:
    lab = make_lab(safety=SafetyConfig(loop_timeout=1.0, fatal_contracts=("P1",)))
    with lab.driver as d:
        d.reset(poses=START)
        run_loop(lab, 0.1, {"r1": WheelSpeeds(0.1, 0.1)})
        d.watchdog.report_breach("P1", "tracking error 4 cm > δ")
        assert "contract 'P1' breached" in _expect_stop(lab, "contract", {"r1": WheelSpeeds(0.1, 0.1)})


def test_exception_in_the_loop_stops_the_robots_first() -> None:
    lab = make_lab()
    with pytest.raises(RuntimeError, match="planner blew up"), lab.driver as d:
        d.reset(poses=START)
        run_loop(lab, 0.1, {"r1": WheelSpeeds(0.1, 0.1)})
        raise RuntimeError("planner blew up")
    ev = lab.driver.safety_events[0]
    assert ev.kind == "exception" and "planner blew up" in ev.message
    assert lab.plant.last_command("r1") == WheelSpeeds(0.0, 0.0)


def test_ctrl_c_in_the_loop_stops_the_robots_first() -> None:
    """KeyboardInterrupt inside ``with driver:``: an 'interrupt' safety event, zero speeds delivered to every
    robot (the latched command and what the emulated firmware received), then the interrupt propagates."""
    lab = make_lab()
    with pytest.raises(KeyboardInterrupt), lab.driver as d:
        d.reset(poses=START)
        run_loop(lab, 0.2, {"r1": WheelSpeeds(0.1, 0.1), "r2": WheelSpeeds(0.1, -0.1)})
        assert lab.plant.last_command("r1") == WheelSpeeds(0.1, 0.1)
        raise KeyboardInterrupt
    ev = lab.driver.safety_events[0]
    assert ev.kind == "interrupt" and "KeyboardInterrupt" in ev.message
    for n, address in (("r1", 3001), ("r2", 3002)):
        assert lab.plant.last_command(n) == WheelSpeeds(0.0, 0.0)
        cmd = lab.driver.radio.command(address)
        assert (cmd.left, cmd.right) == (0.0, 0.0)
        assert lab.driver.radio.sent_since_mark(address) >= lab.driver.config.safety.stop_repeats


def test_reset_names_the_robot_that_does_not_answer() -> None:
    lab = make_lab(startup_timeout=0.3)
    lab.base_station.unreachable.add(3002)
    with lab.driver as d, pytest.raises(DriverError, match=r"not answering.*r2 \(address 3002"):
        d.reset(poses=START)


def test_reset_refuses_low_battery() -> None:
    lab = make_lab(battery_adc={"r1": 790})
    with lab.driver as d, pytest.raises(DriverError, match=r"battery low.*r1 \(address 3001.*6%"):
        d.reset(poses=START)


def test_reset_checks_the_start_pose() -> None:
    lab = make_lab()
    with lab.driver as d:
        d.reset(poses=START)
        d.place_robots = None  # nobody moves the robots now, as in the lab
        with pytest.raises(DriverError, match=r"robot r1 .* is at \(0\.100, 0\.100"):
            d.reset(poses={"r1": (0.3, 0.1, 0.0), "r2": START["r2"]})


@pytest.mark.parametrize("version", [(3, 0), (4, 0)])
def test_older_natnet_versions(version: tuple[int, int]) -> None:
    lab = make_lab(natnet_version=version)
    with lab.driver as d:
        obs = d.reset(poses=START)
        assert d.mocap.version == version
        assert obs.robots["r2"].pose == pytest.approx(START["r2"], abs=1e-3)


def test_unknown_robot_and_the_speed_cap() -> None:
    """Issue 26 item 5: the default cap (0.55 m/s, RadioConfig's derivation: v_max 0.5 + 0.05 of turning)
    passes a command at the cap, and refuses one above it: nothing latched, every robot stopped, logged."""
    assert RadioConfig().wheel_speed_max == pytest.approx(0.5 + 0.05)
    lab = make_lab()
    with lab.driver as d:
        d.reset(poses=START)
        with pytest.raises(KeyError, match="unknown robot 'r9'"):
            d.command({"r9": WheelSpeeds(0.0, 0.0)})
        d.command({"r1": WheelSpeeds(0.55, -0.55), "r2": WheelSpeeds(0.2, 0.2)})
        d.pause(0.05)
        cmd = lab.plant.last_command("r1")
        assert cmd.left == pytest.approx(0.55, abs=0.01) and cmd.right == pytest.approx(-0.55, abs=0.01)
        with pytest.raises(SafetyStopError, match=r"commanded \(0\.560, 0\.100\) m/s, beyond radio\.wheel_speed_max"):
            d.command({"r1": WheelSpeeds(0.56, 0.1)})
        assert d.watchdog.tripped.kind == "command" and d.watchdog.tripped.robot == "r1"
        assert (d.radio.command(3001).left, d.radio.command(3001).right) == (0.0, 0.0)  # stopped, not latched
        assert (d.radio.command(3002).left, d.radio.command(3002).right) == (0.0, 0.0)


def test_the_lab_refuses_a_tracker_faster_than_the_radio_cap() -> None:
    from hiercon_mj.drivers.lab import _check_speed_caps
    from hiercon_mj.errors import ConfigError

    exp = SimpleNamespace(tracking=SimpleNamespace(wheel_speed_max=0.6))
    with pytest.raises(ConfigError, match=r"wheel_speed_max = 0\.6 m/s exceeds \[lab\.radio\] wheel_speed_max = 0\.55"):
        _check_speed_caps(exp, LabConfig())
    _check_speed_caps(SimpleNamespace(tracking=SimpleNamespace(wheel_speed_max=0.55)), LabConfig())


@pytest.mark.parametrize(
    ("mode", "speed", "kind"),
    [("repeat", 0.3, "mocap"), ("pose", 0.3, "stale"), ("pose", 0.05, "stale")],
    ids=["same-frame-again", "pose-frozen-0.3", "pose-frozen-0.05"],
)
def test_a_frozen_mocap_stream_stops_the_robots(mode: str, speed: float, kind: str) -> None:
    """Issue 26 item 3: a server that sends its last frame again (same number) or new frames with the poses
    frozen stops the robots, at the default limits, within the closed-form time of SafetyConfig's derivation:
    the same frame again is no new sample, so the mocap timeout (0.3 s) trips; frozen poses trip the
    mocap/odometry bound once ``v τ > stale_distance + stale_ratio v W`` (τ = 0.03 / v + 0.075 = 0.175 s at
    0.3 m/s), and at 0.05 m/s, where the window never holds that much travel, the frozen-pose rule at
    τ = W = 0.3 s. Each bound gets 0.06 s for the watchdog period (0.02 s), a mocap frame (0.01 s) and an
    odometry packet's age (≤ 0.03 s)."""
    lab = make_lab(safety=SafetyConfig(loop_timeout=1.0))
    d = lab.driver
    c = d.config.safety
    with d:
        d.reset(poses=START)
        go = {"r1": WheelSpeeds(speed, speed)}
        run_loop(lab, 0.4, go)
        t_fault, x_fault = d.clock(), lab.plant.true_pose("r1")[0]
        lab.natnet.freeze(mode)
        msg = _expect_stop(lab, kind, go)
        ev = d.watchdog.tripped
        latency = ev.time - t_fault
        travel = lab.plant.true_pose("r1")[0] - x_fault  # to standstill (0.3 s after the trip)
        if mode == "repeat":
            expect = c.mocap_timeout
            assert "frames arrived again with an old frame number" in msg and d.mocap.repeated_frames > 0
        elif speed * c.stale_window * (1 - c.stale_ratio) > c.stale_distance:
            expect = c.stale_distance / speed + c.stale_ratio * c.stale_window
            assert "mocap and odometry of robot r1" in msg and "disagree" in msg
        else:
            expect = c.stale_window
            assert "mocap pose of robot r1" in msg and "frozen" in msg
        print(f"\n{mode} at {speed} m/s: tripped {latency * 1000:.0f} ms after the fault (closed form "
              f"{expect * 1000:.0f} ms), robot travelled {travel * 1000:.1f} mm to standstill")
        assert latency <= expect + 0.06
        assert travel <= speed * (expect + 0.06) + 0.02  # plus braking
