"""Config of the lab section (``[lab]`` of an experiment): robots, radio, mocap, safety, EKF.

Plain frozen dataclasses that import no driver code (no radio, USB, NatNet or watchdog module), so that
loading an experiment never loads the lab's hardware code. The lab modules use these classes and re-export
them under their old homes (``drivers.lab.LabConfig``, ``drivers.natnet.MocapConfig``, ...).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from hiercon_mj.config import field
from hiercon_mj.drivers.base import check_rates, wrap_angle

__all__ = [
    "COMMAND_PORT",
    "DATA_PORT",
    "MULTICAST_GROUP",
    "PRODUCT_ID",
    "VENDOR_ID",
    "EkfConfig",
    "LabConfig",
    "LabRobotConfig",
    "MocapConfig",
    "MocapTransform",
    "RadioConfig",
    "SafetyConfig",
]

#: USB vendor / product id of the Elisa-3 base station (Nordic nRF24L01+ dongle).
VENDOR_ID = 0x1915
PRODUCT_ID = 0x0101
#: NatNet multicast group, command port and data port (OptiTrack defaults).
MULTICAST_GROUP = "239.255.42.99"
COMMAND_PORT = 1510
DATA_PORT = 1511


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Watchdog limits (seconds unless noted).

    The stale-mocap limits (a frozen stream that keeps sending the same pose, or mocap that disagrees with
    odometry), derived for the Elisa-3 lab: ``stale_distance`` = 0.03 m covers the difference of two mocap
    samples (4σ of σ = 2 mm per axis, √2 · 4 · 2 ≈ 11 mm; ``EkfConfig.mocap_position_std``), the odometry's
    1 mm resolution at both ends (2 mm), and the two streams' different latencies (≤ 30 ms at the 0.55 m/s
    radio cap ≈ 17 mm); ``stale_ratio`` = 0.25 is 5 × the odometry's 5 % per metre scale error
    (``EkfConfig.odom_translation_std``). A frozen stream then stops a robot driving at v within
    ``0.03 / v + 0.25 · stale_window`` (0.18 s at 0.3 m/s); a slower one (below (0.03 / 0.75) / 0.3 =
    0.13 m/s the window never holds enough travel) is caught when its pose stayed bit-identical for
    ``stale_window`` while a wheel turned ``frozen_odometry`` = 5 mm (five odometry counts): a tracked
    rigid body's float32 pose changes every camera frame while it moves.
    """

    period: float = field(0.02, unit="s", doc="watchdog check period [s]")
    loop_timeout: float = field(0.5, unit="s",
                                doc="stop when the control loop has not called the driver for this long [s]")
    mocap_timeout: float = field(0.3, unit="s", doc="stop when a robot has no valid mocap pose for this long [s]")
    link_timeout: float = field(0.5, unit="s",
                                doc="stop when a robot has not acknowledged a radio packet for this long [s]")
    workspace_margin: float = field(0.05, unit="m",
                                    doc="stop when a robot is farther than this outside the workspace [m]")
    fatal_contracts: tuple[str, ...] = field((), doc="contract names whose breach stops the robots ('*' = all)")
    stale_window: float = field(
        0.3, unit="s",
        doc="window over which a robot's mocap travel is compared with its odometry travel; also how long "
        "a bit-identical mocap pose may last while the wheels turn [s]"
    )
    stale_distance: float = field(
        0.03, unit="m",
        doc="stop when |odometry travel - mocap travel| over stale_window exceeds this plus stale_ratio x "
        "the larger of them [m]"
    )
    stale_ratio: float = field(0.25, unit="-",
                               doc="relative part of the mocap/odometry bound (odometry scale error) [-]")
    frozen_odometry: float = field(
        0.005, unit="m",
        doc="stop when the mocap pose stayed bit-identical for stale_window while a wheel travelled more "
        "than this [m]"
    )
    stop_repeats: int = field(10, unit="count",
                              doc="zero-speed packets each robot must have been sent when stop() returns")
    min_ack_ratio: float = field(0.8, unit="1",
                                 doc="`hiercon lab check` fails a robot whose radio ack ratio is below this")

    def __post_init__(self) -> None:
        for name in ("period", "loop_timeout", "mocap_timeout", "link_timeout", "stale_window"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a positive number of seconds, got {v!r}")
        for name in ("stale_distance", "stale_ratio", "frozen_odometry"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"`{name}` must be a finite number ≥ 0, got {v!r}")
        if not (isinstance(self.workspace_margin, int | float) and self.workspace_margin >= 0):
            raise ValueError(f"`workspace_margin` must be ≥ 0 m, got {self.workspace_margin!r}")
        if not (isinstance(self.min_ack_ratio, int | float) and 0.0 <= self.min_ack_ratio <= 1.0):
            raise ValueError(f"`min_ack_ratio` must be in [0, 1], got {self.min_ack_ratio!r}")
        if not (isinstance(self.stop_repeats, int) and self.stop_repeats >= 1):
            raise ValueError(f"`stop_repeats` must be an integer ≥ 1, got {self.stop_repeats!r}")


@dataclasses.dataclass(frozen=True)
class EkfConfig:
    """Noise model and gating of :class:`EkfEstimator` (standard deviations unless said otherwise)."""

    odom_translation_std: float = field(0.05, unit="m/m", doc="odometry translation error per metre travelled [m/m]")
    odom_rotation_std: float = field(0.05, unit="rad/rad", doc="odometry heading error per radian turned [rad/rad]")
    odom_heading_per_metre_std: float = field(
        0.2, unit="rad/m", doc="odometry heading error per metre travelled (wheel asymmetry) [rad/m]"
    )
    process_position_rate: float = field(1e-4, unit="m²/s",
                                         doc="position variance growth per second, even at rest [m²/s]")
    process_heading_rate: float = field(1e-3, unit="rad²/s",
                                        doc="heading variance growth per second, even at rest [rad²/s]")
    mocap_position_std: float = field(0.002, unit="m", doc="mocap position noise [m]")
    mocap_heading_std: float = field(0.02, unit="rad", doc="mocap heading noise [rad]")
    initial_position_std: float = field(0.01, unit="m", doc="initial position uncertainty [m]")
    initial_heading_std: float = field(0.05, unit="rad", doc="initial heading uncertainty [rad]")
    gate_chi2: float | None = field(
        16.27, unit="-", doc="outlier gate on the squared Mahalanobis innovation (χ²(3), 16.27 = p 0.999); None = off"
    )
    max_consecutive_rejections: int = field(
        25, unit="count", doc="after this many gated samples in a row the filter re-initialises on the mocap pose"
    )
    history: float = field(0.5, unit="s", doc="how far back a late mocap sample may be fused [s]")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "gate_chi2" and v is None:
                continue
            if f.name == "max_consecutive_rejections":
                if not isinstance(v, int) or v < 1:
                    raise ValueError(f"`max_consecutive_rejections` must be an integer ≥ 1, got {v!r}")
                continue
            positive = f.name in {"mocap_position_std", "mocap_heading_std", "gate_chi2", "history"}
            if not (isinstance(v, int | float) and math.isfinite(v) and (v > 0 if positive else v >= 0)):
                raise ValueError(f"`{f.name}` must be a {'positive' if positive else 'non-negative'} number, got {v!r}")


@dataclasses.dataclass(frozen=True)
class MocapTransform:
    """Mocap frame → planar workspace frame.

    The mocap position is first rotated to Z-up (``up_axis="y"``: (x, y, z)_zup = (x, −z, y)_yup, as
    Motive streams by default; ``"z"``: unchanged), then the planar part is rotated by ``yaw`` and shifted
    by ``translation``. The heading is the yaw of the rigid body's forward axis (its x axis in Z-up
    terms) plus ``yaw`` plus ``heading_offset``.
    """

    up_axis: Literal["y", "z"] = field("y", doc="vertical axis of the mocap frame ('y' = Motive default)")
    yaw: float = field(0.0, unit="rad", doc="rotation of the mocap ground axes into the workspace axes [rad]")
    translation: tuple[float, float] = field((0.0, 0.0), unit="m", doc="workspace position of the mocap origin [m]")
    heading_offset: float = field(0.0, unit="rad", doc="robot heading minus rigid-body heading [rad]")

    def __post_init__(self) -> None:
        if self.up_axis not in ("y", "z"):
            raise ValueError(f"`up_axis` must be 'y' or 'z', got {self.up_axis!r}")

    def apply(self, position: Sequence[float], quaternion: Sequence[float]) -> np.ndarray:
        """``(3,)`` workspace pose (x [m], y [m], θ [rad]) of a rigid body (position [m], (qx, qy, qz, qw))."""
        qx, qy, qz, qw = quaternion
        # body x axis in mocap coordinates: first column of the rotation matrix
        forward = (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz), 2.0 * (qx * qz - qw * qy))
        return self.apply_axis(position, forward)

    def apply_axis(self, position: Sequence[float], forward: Sequence[float]) -> np.ndarray:
        """Same as :meth:`apply`, from the body's forward (x) axis in mocap coordinates (3,)."""
        fx, fy, fz = forward
        px, py, pz = position
        if self.up_axis == "y":
            gx, gy = px, -pz
            hx, hy = fx, -fz
        else:
            gx, gy = px, py
            hx, hy = fx, fy
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x = c * gx - s * gy + self.translation[0]
        y = s * gx + c * gy + self.translation[1]
        theta = math.atan2(hy, hx) + self.yaw + self.heading_offset
        return np.array([x, y, wrap_angle(theta)])

    def inverse(
        self, pose: Sequence[float], *, height: float = 0.0
    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """Mocap (position, quaternion) of a planar workspace pose: the emulator's direction."""
        x, y, theta = pose
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.translation[0], y - self.translation[1]
        gx, gy = c * dx + s * dy, -s * dx + c * dy
        yaw_body = theta - self.yaw - self.heading_offset
        h = 0.5 * yaw_body
        if self.up_axis == "y":  # rotation about the mocap +y axis (= workspace +z)
            return (gx, height, -gy), (0.0, math.sin(h), 0.0, math.cos(h))
        return (gx, gy, height), (0.0, 0.0, math.sin(h), math.cos(h))


@dataclasses.dataclass(frozen=True)
class MocapConfig:
    """Motion-capture connection and frame transform."""

    backend: Literal["natnet"] = field("natnet", doc="'natnet' (OptiTrack Motive; the only backend)")
    server_address: str = field("127.0.0.1", doc="mocap server IP (NatNet commands)")
    local_address: str = field("0.0.0.0", doc="local interface IP to bind / join multicast on")
    multicast: bool = field(False, doc="receive frames on the multicast group (else unicast)")
    multicast_group: str = field(MULTICAST_GROUP, doc="NatNet multicast group")
    command_port: int = field(COMMAND_PORT, unit="-", doc="server command port")
    data_port: int = field(DATA_PORT, unit="-", doc="data port to listen on (0 = only the command socket, unicast)")
    natnet_version: str = field("auto", doc="'auto' (ask the server) or 'major.minor', e.g. '4.1'")
    rigid_bodies: dict[str, int] = field(default_factory=dict, unit="-", doc="robot name → rigid-body id")
    rigid_body_names: dict[str, str] = field(
        default_factory=dict, doc="robot name → rigid-body name in Motive (resolved from the model definitions)"
    )
    transform: MocapTransform = field(default_factory=MocapTransform, doc="mocap → workspace frame")
    extra_latency: float = field(0.0, unit="s", doc="latency added to the server-reported one [s]")
    keepalive_period: float = field(1.0, unit="s", doc="unicast keep-alive / reconnect period [s]")

    def __post_init__(self) -> None:
        if self.backend != "natnet":
            raise ValueError(f"`backend` must be 'natnet' (the only mocap backend), got {self.backend!r}")
        if self.natnet_version != "auto":
            try:
                major, _minor = (int(p) for p in self.natnet_version.split("."))
            except ValueError:
                raise ValueError(
                    f"`natnet_version` must be 'auto' or 'major.minor', got {self.natnet_version!r}"
                ) from None
            if major < 3:
                raise ValueError(f"`natnet_version` {self.natnet_version!r} is not supported (need ≥ 3.0)")
        ids = list(self.rigid_bodies.values())
        if len(set(ids)) != len(ids):
            raise ValueError(f"rigid-body ids must be unique, got {self.rigid_bodies}")
        rb_names = list(self.rigid_body_names.values())
        if len(set(rb_names)) != len(rb_names) or not all(isinstance(n, str) and n for n in rb_names):
            raise ValueError(f"rigid-body names must be unique non-empty strings, got {self.rigid_body_names}")


@dataclasses.dataclass(frozen=True)
class LabRobotConfig:
    """One real robot: its name in the experiment, radio address, mocap rigid body (by id, by name, or both)."""

    name: str = field(doc="robot name (as in [[robots]])")
    address: int = field(unit="-", doc="radio address: the 4-digit number printed on the robot")
    rigid_body: int = field(0, unit="-", doc="mocap rigid-body (streaming) id (0 = find it by `rigid_body_name`)")
    rigid_body_name: str = field("", doc="mocap rigid-body name, looked up in the server's model definitions")

    def __post_init__(self) -> None:
        if not (isinstance(self.address, int) and 0 < self.address <= 0xFFFF):
            raise ValueError(f"robot {self.name!r}: `address` must be in 1..65535, got {self.address!r}")
        if not (isinstance(self.rigid_body, int) and self.rigid_body >= 0):
            raise ValueError(
                f"robot {self.name!r}: `rigid_body` must be an id ≥ 1 (0 = by name), got {self.rigid_body!r}"
            )
        if self.rigid_body == 0 and not self.rigid_body_name:
            raise ValueError(f"robot {self.name!r}: give its mocap `rigid_body` id or its `rigid_body_name`")


@dataclasses.dataclass(frozen=True)
class RadioConfig:
    """The USB base station and the transfer thread.

    ``wheel_speed_max`` protects: a command whose left or right rim speed exceeds it is refused (the
    watchdog trips with kind ``"command"`` and stops every robot; the event is logged). Its default,
    0.55 m/s, is what the controllers need plus little margin, below the Elisa-3's full speed (0.6 m/s):

    * thesis mode: the MPC bounds the mid-level model's speed, ``|vx| + |vy| ≤ v_max = 0.5 m/s``
      (``[mpc] v_max``), so the reference moves at ``‖v‖₂ ≤ ‖v‖₁ ≤ 0.5 m/s``; a wheel needs
      ``|v| + |ω| L/2`` (the A1 actuation bound of the contracts), and 0.05 m/s more allows turning at
      ``|ω| ≤ 0.05 / (0.041 / 2) = 2.4 rad/s`` at that top speed (L = 0.041 m); turning in place before a
      move needs ``align_omega_max · L/2 = 6 · 0.0205 = 0.12 m/s``;
    * hardware mode (go-to-point): at most ``goto_v_max + goto_k_omega · goto_rotate_threshold · L/2 =
      0.3 + 6 · 0.6 · 0.0205 = 0.37 m/s`` while driving and ``goto_omega_max · L/2 = 0.21 m/s`` turning.

    The tracker saturates its own commands at ``[tracking] wheel_speed_max`` (keeping the curvature); the
    lab driver refuses to start when that exceeds this cap, so only a misbehaving controller is refused.
    """

    period: float = field(0.004, unit="s", doc="seconds between packets (≥ 0.004, the base station's cadence)")
    usb_timeout_ms: int = field(20, unit="ms", doc="USB read/write timeout [ms]")
    vendor_id: int = field(VENDOR_ID, unit="-", doc="USB vendor id of the base station")
    product_id: int = field(PRODUCT_ID, unit="-", doc="USB product id of the base station")
    device_index: int = field(0, unit="-", doc="which base station, when several are plugged in")
    wheel_speed_max: float = field(
        0.55, unit="m/s", doc="a command above ± this rim speed [m/s] is refused: the watchdog stops every robot "
        "(default: the MPC's speed bound 0.5 m/s plus 0.05 m/s of turning, see RadioConfig)"
    )
    hold_zero_after: int = field(
        5, unit="count",
        doc="send zero speeds to a robot after this many consecutive unacknowledged packets (0 = never)"
    )
    reset_odometry: bool = field(
        True, doc="reset the on-board odometry at reset() (firmware flags0 bit 4: also recalibrates the sensors)"
    )
    speed_window: float = field(0.1, unit="s",
                                doc="window over which wheel speeds are differentiated from odometry [s]")

    def __post_init__(self) -> None:
        v = self.wheel_speed_max
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"`wheel_speed_max` must be a positive rim speed [m/s], got {v!r}")


@dataclasses.dataclass(frozen=True)
class LabConfig:
    """Config of the lab driver (the experiment's ``[lab]`` section)."""

    robots: tuple[LabRobotConfig, ...] = field((), doc="the real robots (name, radio address, rigid body)")
    radio: RadioConfig = field(default_factory=RadioConfig, doc="base station and transfer thread")
    mocap: MocapConfig = field(
        default_factory=MocapConfig, doc="motion capture (its rigid_bodies map is filled from robots)"
    )
    safety: SafetyConfig = field(default_factory=SafetyConfig, doc="watchdog limits")
    estimator: Literal["passthrough", "ekf"] = field("ekf", doc="estimator behind the watchdog's workspace check")
    ekf: EkfConfig = field(default_factory=EkfConfig, doc="EKF noise model (estimator = 'ekf')")
    observation_period: float = field(0.01, unit="s", doc="mocap period the controller may rely on [s]")
    command_period: float = field(0.01, unit="s", doc="command period [s] (the radio repeats the latched command)")
    pose_timeout: float = field(0.05, unit="s", doc="a pose sample older than this is reported as missing (None) [s]")
    startup_timeout: float = field(3.0, unit="s", doc="how long reset() waits for radio answers and mocap [s]")
    battery_min: float = field(0.15, unit="1", doc="refuse to start / flag health below this state of charge [0..1]")
    pose_tolerance: float = field(0.05, unit="m", doc="reset(): max distance between mocap and the expected start [m]")
    heading_tolerance: float = field(0.35, unit="rad", doc="reset(): max heading error at the start [rad]")
    compensation: tuple[str, ...] = field(
        (), doc="compensation presets (wheel maps, one per robot; each names its robot and radio address); () = off")
    wheel_loop: str = field("off", doc="PC-side wheel-speed loop on mocap: 'off', 'pi' or 'p'; needs presets")
    compensation_predict: bool = field(
        False, doc="latency-aware observations: poses moved forward by the commands in flight (needs presets)")

    def __post_init__(self) -> None:
        if self.wheel_loop not in ("off", "pi", "p"):
            raise ValueError(f"`wheel_loop` must be 'off', 'pi' or 'p', got {self.wheel_loop!r}")
        names = [r.name for r in self.robots]
        if len(set(names)) != len(names):
            raise ValueError(f"lab robot names must be unique, got {names}")
        for what in ("address", "rigid_body", "rigid_body_name"):
            vals = [getattr(r, what) for r in self.robots if getattr(r, what)]
            if len(set(vals)) != len(vals):
                raise ValueError(f"lab robot `{what}` values must be unique, got {vals}")
        if not 0.0 <= self.battery_min < 1.0:
            raise ValueError(f"`battery_min` must be in [0, 1), got {self.battery_min!r}")
        check_rates(observation=self.observation_period, command=self.command_period)

    def robot(self, name: str) -> LabRobotConfig:
        """The entry of robot ``name``. Raises ``KeyError`` naming the known robots."""
        for r in self.robots:
            if r.name == name:
                return r
        raise KeyError(f"robot {name!r} is not in the lab config (known: {[r.name for r in self.robots]})")
