"""Elisa-3 radio: the USB base station's packets, the transport, and the transfer thread.

Byte layout (GCtronic ``elisa3_remote_library`` ``elisa3-lib.c``/``usb-comm.c`` and
``elisa3_firmware_advanced`` ``mirf.c``; the field tables with their citations are in
:mod:`hiercon_mj.drivers.emulators.layouts`):

* PC → base station, one 64-byte bulk transfer (``usb_send`` always hands libusb 64 bytes): byte 0 =
  command (``0x27`` change robot state), then 4 robot blocks of 15 bytes; block ``k`` starts at
  ``1 + 15 k``: ``+0..+2`` LED red, blue, green (0..100), ``+3`` flags0, ``+4`` right speed, ``+5`` left
  speed, ``+6`` 8 green LEDs (bit i = LED i), ``+7`` flags1, ``+8`` rolling payload id (0..255; identical
  payloads are not delivered twice), ``+9..+12`` unused, ``+13, +14`` robot address high byte, low byte;
  bytes 61..63 unused (zero). An unused slot has address 0, speeds 0x80 and the payload id (as the library
  fills it).
* Speed byte: sign-magnitude, bit 7 set = forward, magnitude 0..127 in units of 5 mm/s; zero is sent as
  ``0x80`` (as the GCtronic library does).
* Sleep: the firmware sleeps (60 s) only when block bytes 0..5 are exactly ``0, 0, 0, 0x08, 0, 0`` (so the
  speeds are ``0x00``, not ``0x80``); :attr:`RobotCommand.sleep` builds that block.
* Base station → PC, 64 bytes = 4 blocks of 16, block ``k`` answers command block ``k``. Byte 0 is the
  status: 0 sent but no ack, 1 ack without payload, 2 transfer failed — GCtronic's library counts all three
  as errors — and ≥ 3 the id of the sensor packet in bytes 1..15. Sensor values are the firmware's
  16-bit ``int``: signed, little-endian. The robot rotates ids 3..7 (see :data:`SENSOR_PACKETS`).
* Packet 7's θ is ``(int16)(θ · 573)`` of a θ the firmware never wraps: the int16 wraps every
  65536 / 573 ≈ 114.4 rad, which is not a whole number of turns, so :class:`RadioLink` unwraps the counts
  continuously (:attr:`RobotState.odometry_pose`).

:class:`RadioLink` runs the exchange in a thread, one packet every ``period`` (≥ 4 ms), cycling groups of
four robots when there are more than four, and keeps the latest sensor state and link statistics of
every robot; readers take a snapshot under a short lock and never wait for the radio.

Radio loss: the firmware has no command timeout — a robot that stops hearing the radio keeps its last
speeds. :class:`RadioLink` therefore (a) transmits zero speeds to a robot after ``hold_zero_after``
consecutive unacknowledged exchanges, so that the first packet to get through again stops it, and (b)
tracks which speeds the robot may be running (the last acknowledged command plus any sent since without an
ack): :attr:`LinkStats.may_be_moving`.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Protocol

from hiercon_mj.drivers.lab_config import PRODUCT_ID, VENDOR_ID
from hiercon_mj.errors import DriverError
from hiercon_mj.wheels import SPEED_MAX_COUNT, SPEED_UNIT, decode_speed, encode_speed
from hiercon_mj.worker import Worker

__all__ = [
    "BLOCK_SIZE",
    "CMD_CHANGE_STATE",
    "ENDPOINT_IN",
    "ENDPOINT_OUT",
    "PACKET_SIZE",
    "PACKET_USED",
    "PRODUCT_ID",
    "REPLY_SIZE",
    "SENSOR_PACKETS",
    "SPEED_MAX_COUNT",
    "SPEED_UNIT",
    "UDEV_RULE",
    "VENDOR_ID",
    "AmbientGroundPacket",
    "AmbientPacket",
    "CommandBlock",
    "GroundPacket",
    "LinkStats",
    "OdometryPacket",
    "ProximityPacket",
    "RadioLink",
    "ReplyBlock",
    "RobotCommand",
    "RobotState",
    "Transport",
    "UsbTransport",
    "battery_fraction",
    "decode_packet",
    "decode_reply",
    "decode_speed",
    "encode_packet",
    "encode_reply",
    "encode_speed",
    "find_base_station",
]

ENDPOINT_OUT = 0x01
ENDPOINT_IN = 0x81
CMD_CHANGE_STATE = 0x27
CMD_BOOTLOADER = 0x28
BLOCK_SIZE = 15
ROBOTS_PER_PACKET = 4
PACKET_USED = 1 + ROBOTS_PER_PACKET * BLOCK_SIZE  # 61 bytes carry data
PACKET_SIZE = 64  # the USB transfer (usb-comm.c usb_send: always 64 bytes)
REPLY_BLOCK_SIZE = 16
REPLY_SIZE = ROBOTS_PER_PACKET * REPLY_BLOCK_SIZE  # 64

# flags0 bits
FLAG_BACK_IR = 0x01
FLAG_FRONT_IR = 0x02
FLAG_TV_REMOTE = 0x04
FLAG_SLEEP = 0x08
FLAG_CALIBRATE = 0x10
FLAG_OBSTACLE_AVOIDANCE = 0x40
FLAG_CLIFF_AVOIDANCE = 0x80
# flags1 bits
FLAG1_ODOMETRY_CALIBRATION = 0x01

STATUS_NO_ACK = 0
STATUS_ACK = 1  # "ack without payload": an error for GCtronic's library (RX_buffer[0] <= 2)
STATUS_FAILED = 2

#: θ counts per radian in packet 7 (firmware: ``lastTheta*573.0``, "573 = 1800/PI").
THETA_COUNTS_PER_RAD = 573.0
#: Gyro Z in packet 7 byte 15: ``clamp(gyroZ)>>6`` of the LSM6DS3 raw value at 15.625 mdps/LSB (firmware
#: comment), i.e. 64 × 15.625 mdps = 1 °/s per count (Elisa-3.5; 0 on robots without the gyro).
GYRO_DEG_S_PER_COUNT = 64 * 0.015625
#: Heading in packet 6 byte 15: ``heading>>1`` of a 0..359° magnetometer heading, 2° per count.
HEADING_DEG_PER_COUNT = 2.0

#: Battery ADC counts of a full and an empty battery (GCtronic library).
BATTERY_ADC_FULL = 934
BATTERY_ADC_EMPTY = 780

#: udev rule giving non-root users access to the base station (installed as package data too).
UDEV_RULE = 'SUBSYSTEM=="usb", ATTRS{idVendor}=="1915", ATTRS{idProduct}=="0101", MODE="0666", TAG+="uaccess"'


# ----------------------------------------------------------------------------------------------- speeds
# encode_speed / decode_speed: the one codec in hiercon_mj.wheels (imported above, re-exported here)


def battery_fraction(adc: int) -> float:
    """State of charge in [0, 1] from the battery ADC (linear between 780 empty and 934 full)."""
    return min(1.0, max(0.0, (adc - BATTERY_ADC_EMPTY) / (BATTERY_ADC_FULL - BATTERY_ADC_EMPTY)))


# ---------------------------------------------------------------------------------------------- commands
@dataclasses.dataclass(frozen=True)
class RobotCommand:
    """What one robot is told in one block. Speeds in m/s, LEDs 0..100, ``green_leds`` a bit mask."""

    address: int
    left: float = 0.0
    right: float = 0.0
    red: int = 0
    green: int = 0
    blue: int = 0
    green_leds: int = 0
    flags0: int = 0
    flags1: int = 0
    sleep: bool = False  # the firmware's sleep block: bytes 0..5 = 0, 0, 0, 0x08, 0, 0 (speeds 0x00)

    def __post_init__(self) -> None:
        if self.flags0 & FLAG_SLEEP:
            raise ValueError(
                f"flags0 0x{self.flags0:02x} has the sleep bit: use `sleep=True`, which sends the exact block the "
                "firmware sleeps on (0, 0, 0, 0x08, 0, 0)"
            )
        if not (isinstance(self.address, int) and 0 < self.address <= 0xFFFF):
            raise ValueError(f"robot `address` must be an integer in 1..65535, got {self.address!r}")
        for name in ("red", "green", "blue"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 100):
                raise ValueError(f"LED `{name}` must be an integer in 0..100, got {v!r}")
        for name in ("green_leds", "flags0", "flags1"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 0xFF):
                raise ValueError(f"`{name}` must be a byte 0..255, got {v!r}")


@dataclasses.dataclass(frozen=True)
class CommandBlock:
    """One decoded 15-byte command block (what the base station forwards to one robot)."""

    address: int
    red: int
    blue: int
    green: int
    flags0: int
    right_byte: int
    left_byte: int
    green_leds: int
    flags1: int
    payload_id: int
    raw: bytes

    @property
    def sleep(self) -> bool:
        """Whether the firmware goes to sleep on this block (bytes 0..5 exactly 0, 0, 0, 0x08, 0, 0)."""
        return self.raw[:6] == bytes([0, 0, 0, FLAG_SLEEP, 0, 0])

    @property
    def left(self) -> float:
        """Left rim speed [m/s]."""
        return decode_speed(self.left_byte)

    @property
    def right(self) -> float:
        """Right rim speed [m/s]."""
        return decode_speed(self.right_byte)


def _encode_block(cmd: RobotCommand, payload_id: int, unit: float) -> bytes:
    block = bytearray(BLOCK_SIZE)
    if cmd.sleep:  # elisa3-lib.c sleep branch: everything zero but flags0 = 0x08, payload id, address
        block[3] = FLAG_SLEEP
        block[8] = payload_id
        block[13] = (cmd.address >> 8) & 0xFF
        block[14] = cmd.address & 0xFF
        return bytes(block)
    block[0], block[1], block[2] = cmd.red, cmd.blue, cmd.green
    block[3] = cmd.flags0
    block[4] = encode_speed(cmd.right, unit=unit)
    block[5] = encode_speed(cmd.left, unit=unit)
    block[6] = cmd.green_leds
    block[7] = cmd.flags1
    block[8] = payload_id
    block[13] = (cmd.address >> 8) & 0xFF
    block[14] = cmd.address & 0xFF
    return bytes(block)


def _unused_block(payload_id: int) -> bytes:
    """An unused slot as GCtronic's library fills it: address 0, speeds ``speed(0) = 0x80``, the payload id."""
    block = bytearray(BLOCK_SIZE)
    block[4] = block[5] = 0x80
    block[8] = payload_id
    return bytes(block)


def encode_packet(
    commands: Sequence[RobotCommand | None], payload_id: int, *, unit: float = SPEED_UNIT
) -> bytes:
    """The 64-byte PC → base station transfer for up to 4 robots (``None`` = unused slot: address 0, zero
    speeds 0x80, the payload id, as ``transferData()`` writes it; bytes 61..63 zero).

    Raises ``ValueError`` for more than 4 commands or a payload id outside 0..255.
    """
    if len(commands) > ROBOTS_PER_PACKET:
        raise ValueError(f"a packet carries at most 4 robots, got {len(commands)}")
    if not (isinstance(payload_id, int) and 0 <= payload_id <= 255):
        raise ValueError(f"`payload_id` must be in 0..255, got {payload_id!r}")
    out = bytearray([CMD_CHANGE_STATE])
    for k in range(ROBOTS_PER_PACKET):
        cmd = commands[k] if k < len(commands) else None
        out += _encode_block(cmd, payload_id, unit) if cmd is not None else _unused_block(payload_id)
    out += bytes(PACKET_SIZE - PACKET_USED)
    return bytes(out)


def decode_packet(packet: bytes | bytearray | Sequence[int]) -> tuple[CommandBlock | None, ...]:
    """Decode a 64-byte command transfer into 4 blocks (``None`` for an unused slot, address 0).

    Raises ``ValueError`` for a wrong length or command byte.
    """
    data = bytes(packet)
    if len(data) != PACKET_SIZE:
        raise ValueError(f"a command transfer has {PACKET_SIZE} bytes, got {len(data)}")
    if data[0] != CMD_CHANGE_STATE:
        raise ValueError(f"unsupported command byte 0x{data[0]:02x} (expected 0x27)")
    blocks: list[CommandBlock | None] = []
    for k in range(ROBOTS_PER_PACKET):
        b = data[1 + BLOCK_SIZE * k : 1 + BLOCK_SIZE * (k + 1)]
        address = (b[13] << 8) | b[14]
        if address == 0:
            blocks.append(None)
            continue
        blocks.append(CommandBlock(address, b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8], bytes(b)))
    return tuple(blocks)


# ----------------------------------------------------------------------------------------------- replies
# Sensor packets: every 16-bit value is the firmware's signed ``int`` (``"h"``), sent low byte first.
@dataclasses.dataclass(frozen=True)
class ProximityPacket:
    """Sensor packet 3: proximity 0, 1, 2, 3, 5, 6, 7 (signed counts) and the flag byte."""

    ID = 3
    FORMAT = "<7hB"
    proximity: tuple[int, int, int, int, int, int, int]
    flags: int  # bit0 charging, bit1 button, bit2 charged

    def pack(self) -> bytes:
        """The 15 payload bytes of this packet (little-endian, :attr:`FORMAT`)."""
        return struct.pack(self.FORMAT, *self.proximity, self.flags)

    @classmethod
    def unpack(cls, data: bytes) -> ProximityPacket:
        """Decode the 15 payload bytes (a reply block after its status byte)."""
        v = struct.unpack(cls.FORMAT, data)
        return cls(tuple(v[:7]), v[7])  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class GroundPacket:
    """Sensor packet 4: proximity 4, ground 0..3 (signed counts), accelerometer x, y (1 g = 64), TV remote."""

    ID = 4
    FORMAT = "<7hB"
    proximity4: int
    ground: tuple[int, int, int, int]
    acc_x: int
    acc_y: int
    tv_remote: int

    def pack(self) -> bytes:
        """The 15 payload bytes of this packet (little-endian, :attr:`FORMAT`)."""
        return struct.pack(self.FORMAT, self.proximity4, *self.ground, self.acc_x, self.acc_y, self.tv_remote)

    @classmethod
    def unpack(cls, data: bytes) -> GroundPacket:
        """Decode the 15 payload bytes (a reply block after its status byte)."""
        v = struct.unpack(cls.FORMAT, data)
        return cls(v[0], tuple(v[1:5]), v[5], v[6], v[7])  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class AmbientPacket:
    """Sensor packet 5: ambient proximity 0, 1, 2, 3, 5, 6, 7 (signed counts) and the selector position."""

    ID = 5
    FORMAT = "<7hB"
    ambient: tuple[int, int, int, int, int, int, int]
    selector: int

    def pack(self) -> bytes:
        """The 15 payload bytes of this packet (little-endian, :attr:`FORMAT`)."""
        return struct.pack(self.FORMAT, *self.ambient, self.selector)

    @classmethod
    def unpack(cls, data: bytes) -> AmbientPacket:
        """Decode the 15 payload bytes (a reply block after its status byte)."""
        v = struct.unpack(cls.FORMAT, data)
        return cls(tuple(v[:7]), v[7])  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class AmbientGroundPacket:
    """Sensor packet 6: ambient proximity 4, ambient ground 0..3, accelerometer z, battery ADC, and byte 15:
    the heading ``heading>>1`` (2° per count, 0..179; Elisa-3.5 magnetometer, 0 on older robots)."""

    ID = 6
    FORMAT = "<7hB"
    ambient4: int
    ambient_ground: tuple[int, int, int, int]
    acc_z: int
    battery_adc: int
    heading_raw: int = 0

    def pack(self) -> bytes:
        """The 15 payload bytes of this packet (little-endian, :attr:`FORMAT`)."""
        return struct.pack(
            self.FORMAT, self.ambient4, *self.ambient_ground, self.acc_z, self.battery_adc, self.heading_raw
        )

    @classmethod
    def unpack(cls, data: bytes) -> AmbientGroundPacket:
        """Decode the 15 payload bytes (a reply block after its status byte)."""
        v = struct.unpack(cls.FORMAT, data)
        return cls(v[0], tuple(v[1:5]), v[5], v[6], v[7])  # type: ignore[arg-type]

    @property
    def heading_deg(self) -> float:
        """Byte 15 as a heading [degrees, 0..358] (``byte << 1``, as GCtronic's library decodes it)."""
        return self.heading_raw * HEADING_DEG_PER_COUNT


@dataclasses.dataclass(frozen=True)
class OdometryPacket:
    """Sensor packet 7: integrated wheel distances (int32 mm), θ (int16 counts of θ · 573, wrapping), x, y
    (int16 mm), and byte 15: gyro Z (int8, 1 °/s per count; Elisa-3.5, 0 on older robots)."""

    ID = 7
    FORMAT = "<iihhhb"
    left_mm: int
    right_mm: int
    theta_raw: int
    x_mm: int
    y_mm: int
    gyro_raw: int = 0

    def pack(self) -> bytes:
        """The 15 payload bytes of this packet (little-endian, :attr:`FORMAT`)."""
        return struct.pack(
            self.FORMAT, self.left_mm, self.right_mm, self.theta_raw, self.x_mm, self.y_mm, self.gyro_raw
        )

    @classmethod
    def unpack(cls, data: bytes) -> OdometryPacket:
        """Decode the 15 payload bytes (a reply block after its status byte)."""
        return cls(*struct.unpack(cls.FORMAT, data))

    @property
    def pose(self) -> tuple[float, float, float]:
        """This packet alone: (x [m], y [m], θ [rad]) with θ only known modulo 65536 / 573 rad (use
        :attr:`RobotState.odometry_pose`, which unwraps it across packets)."""
        return self.x_mm / 1000.0, self.y_mm / 1000.0, self.theta_raw / THETA_COUNTS_PER_RAD

    @property
    def gyro_z(self) -> float:
        """Yaw rate [rad/s] from byte 15."""
        return math.radians(self.gyro_raw * GYRO_DEG_S_PER_COUNT)


SensorPacket = ProximityPacket | GroundPacket | AmbientPacket | AmbientGroundPacket | OdometryPacket
#: Sensor packet classes by id (the robot rotates through them, one per acknowledged exchange).
SENSOR_PACKETS: Mapping[int, type] = {
    3: ProximityPacket,
    4: GroundPacket,
    5: AmbientPacket,
    6: AmbientGroundPacket,
    7: OdometryPacket,
}


@dataclasses.dataclass(frozen=True)
class ReplyBlock:
    """One 16-byte reply block: ``status`` (0 no ack, 1 ack without payload, 2 failed, ≥ 3 packet id)."""

    status: int
    packet: SensorPacket | None = None

    @property
    def acked(self) -> bool:
        """The robot answered with a sensor packet (status ≥ 3). Status 1 counts as an error, as in
        GCtronic's library (``RX_buffer[0] <= 2`` → ``numOfErrors++``)."""
        return self.status >= 3


def encode_reply(blocks: Sequence[ReplyBlock | SensorPacket | int]) -> bytes:
    """The 64-byte reply for 4 blocks: a status int, a :class:`ReplyBlock`, or a sensor packet each."""
    if len(blocks) != ROBOTS_PER_PACKET:
        raise ValueError(f"a reply has 4 blocks, got {len(blocks)}")
    out = bytearray()
    for b in blocks:
        if isinstance(b, int):
            b = ReplyBlock(b)
        elif not isinstance(b, ReplyBlock):
            b = ReplyBlock(b.ID, b)
        if b.packet is not None:
            out += bytes([b.packet.ID]) + b.packet.pack()
        else:
            out += bytes([b.status]) + bytes(REPLY_BLOCK_SIZE - 1)
    return bytes(out)


def decode_reply(reply: bytes | bytearray | Sequence[int]) -> tuple[ReplyBlock, ...]:
    """Decode a 64-byte reply into 4 :class:`ReplyBlock` (unknown packet ids keep ``packet=None``).

    Raises ``ValueError`` for a wrong length.
    """
    data = bytes(reply)
    if len(data) != REPLY_SIZE:
        raise ValueError(f"a reply has {REPLY_SIZE} bytes, got {len(data)}")
    out = []
    for k in range(ROBOTS_PER_PACKET):
        b = data[REPLY_BLOCK_SIZE * k : REPLY_BLOCK_SIZE * (k + 1)]
        cls = SENSOR_PACKETS.get(b[0])
        out.append(ReplyBlock(b[0], cls.unpack(b[1:]) if cls is not None else None))
    return tuple(out)


# --------------------------------------------------------------------------------------------- transport
class Transport(Protocol):
    """The two calls of a pyusb device the radio uses (an emulator implements the same)."""

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        """Bulk write of ``data`` to ``endpoint`` (timeout in ms); returns the bytes written."""
        ...

    def read(self, endpoint: int, size_or_buffer: int, timeout: int | None = None) -> Sequence[int]:
        """Bulk read of up to ``size_or_buffer`` bytes from ``endpoint`` (timeout in ms)."""
        ...


_PERMISSION_HELP = (
    "Give your user access to the Elisa-3 base station (USB 1915:0101) with a udev rule: copy "
    "`hiercon_mj/drivers/udev/99-elisa3.rules` to /etc/udev/rules.d/, run "
    "`sudo udevadm control --reload-rules && sudo udevadm trigger`, then unplug and replug the dongle. "
    f"The rule is: {UDEV_RULE}"
)


class UsbTransport:
    """The real base station through pyusb (bundled libusb from ``libusb-package`` when available)."""

    def __init__(self, device: object) -> None:
        self.device = device

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        """pyusb ``Device.write``."""
        return self.device.write(endpoint, data, timeout)  # type: ignore[attr-defined]

    def read(self, endpoint: int, size_or_buffer: int, timeout: int | None = None) -> Sequence[int]:
        """pyusb ``Device.read``."""
        return self.device.read(endpoint, size_or_buffer, timeout)  # type: ignore[attr-defined]

    def close(self) -> None:
        """Release the device (``usb.util.dispose_resources``)."""
        import usb.util

        usb.util.dispose_resources(self.device)


def find_base_station(
    *, vendor_id: int = VENDOR_ID, product_id: int = PRODUCT_ID, index: int = 0
) -> UsbTransport:
    """Open the ``index``-th Elisa-3 base station.

    Raises:
        DriverError: pyusb or libusb missing, no dongle plugged in, or no permission to open it (the
            message says how to install the udev rule).
    """
    try:
        import usb.core
        import usb.util
    except ImportError as exc:  # pragma: no cover - pyusb is a dependency of the lab extra
        raise DriverError("the lab driver needs pyusb: pip install 'hiercon_mj[lab]'") from exc
    backend = None
    try:
        import libusb_package

        backend = libusb_package.get_libusb1_backend()
    except ImportError:
        pass
    try:
        devices = list(usb.core.find(idVendor=vendor_id, idProduct=product_id, find_all=True, backend=backend))
    except usb.core.NoBackendError as exc:
        raise DriverError(
            "no libusb backend found for pyusb: install libusb-1.0 or `pip install libusb-package`"
        ) from exc
    if not devices:
        raise DriverError(
            f"no Elisa-3 base station found (USB {vendor_id:04x}:{product_id:04x}): plug in the radio dongle "
            f"(`lsusb` should list {vendor_id:04x}:{product_id:04x}). If it is listed, it may be a "
            f"permission problem. {_PERMISSION_HELP}"
        )
    if index >= len(devices):
        raise DriverError(f"base station index {index} requested but only {len(devices)} found")
    device = devices[index]
    try:
        try:
            device.set_configuration()
        except usb.core.USBError as exc:
            if getattr(exc, "errno", None) != 16:  # 16 = busy: already configured, claim below
                raise
        usb.util.claim_interface(device, 0)
    except usb.core.USBError as exc:
        if getattr(exc, "errno", None) == 13:
            raise DriverError(f"permission denied opening the base station: {exc}. {_PERMISSION_HELP}") from exc
        raise DriverError(f"cannot open the base station: {exc}") from exc
    return UsbTransport(device)


# ------------------------------------------------------------------------------------------ link + state
@dataclasses.dataclass(frozen=True)
class LinkStats:
    """Link statistics of one robot (counts since start; ``ack_ratio`` over the last ``window`` sends)."""

    address: int
    sent: int
    acked: int
    no_ack: int
    failed: int
    consecutive_failures: int
    last_ack_time: float | None
    ack_ratio: float
    packets: Mapping[int, int]
    empty_acks: int = 0  # status 1 (ack without payload): an error, as in GCtronic's library
    may_be_moving: bool = False  # a non-zero speed may be what the robot last received (see RadioLink)
    confirmed_speeds: tuple[float, float] | None = None  # (left, right) [m/s] of the last acked command
    holding_zero: bool = False  # zero speeds are being sent in place of the latched command (link loss)


@dataclasses.dataclass(frozen=True)
class RobotState:
    """Latest decoded data of one robot with receive times [s, link clock] (``None`` = never received)."""

    address: int
    proximity: tuple[int, ...] | None = None  # 8 values, index = sensor number
    ground: tuple[int, int, int, int] | None = None
    ambient: tuple[int, ...] | None = None
    ambient_ground: tuple[int, int, int, int] | None = None
    acceleration: tuple[int, int, int] | None = None  # raw counts, 1 g = 64
    battery_adc: int | None = None
    selector: int | None = None
    flags: int | None = None
    odometry: OdometryPacket | None = None
    odometry_time: float | None = None
    #: (x [m], y [m], θ [rad]) of the on-board odometry with θ unwrapped across packets (continuous)
    odometry_pose: tuple[float, float, float] | None = None
    heading_deg: float | None = None  # packet 6 byte 15 (Elisa-3.5 magnetometer heading)
    gyro_z: float | None = None  # packet 7 byte 15 [rad/s] (Elisa-3.5 gyro)
    battery_time: float | None = None
    last_ack_time: float | None = None

    @property
    def battery(self) -> float | None:
        """State of charge in [0, 1], or ``None`` before packet 6 arrived."""
        return None if self.battery_adc is None else battery_fraction(self.battery_adc)


class _Slot:
    """Mutable per-robot record inside :class:`RadioLink` (guarded by the link's lock)."""

    def __init__(self, address: int, window: int) -> None:
        self.command = RobotCommand(address)
        self.sent = self.acked = self.no_ack = self.failed = self.consecutive_failures = 0
        self.sent_since_mark = 0
        self.history: collections.deque[bool] = collections.deque(maxlen=window)
        self.packets: dict[int, int] = {}
        self.odometry_history: collections.deque[tuple[float, int, int]] = collections.deque(maxlen=128)
        self.prox = [0] * 8
        self.ambient = [0] * 8
        self.state = RobotState(address)
        self.empty_acks = 0
        self.theta_prev: int | None = None  # last raw θ counts (int16)
        self.theta_counts = 0  # unwrapped θ counts
        self.reset_sends = 0  # packets still to send with the calibrate / odometry-reset flag
        self.discard_odometry = 0  # packet-7 replies to ignore (computed before the reset took effect)
        self.confirmed: tuple[int, int] | None = None  # (left, right) speed bytes of the last acked payload
        self.unconfirmed: set[tuple[int, int]] = set()  # speed bytes sent since then without an ack
        self.holding_zero = False


class RadioLink:
    """The transfer thread: one 61-byte packet every ``period`` seconds, groups of 4 robots cycled.

    Args:
        transport: a pyusb device or anything with the same ``write``/``read`` (:class:`Transport`).
        addresses: robot addresses in order; robot ``i`` goes in group ``i // 4``, slot ``i % 4``.
        period: seconds between exchanges (≥ 0.004 s, the base station's cadence).
        usb_timeout_ms: timeout of each USB read/write [ms].
        window: sends over which :attr:`LinkStats.ack_ratio` is computed.
        clock: monotonic clock [s] (injected for tests).
        hold_zero_after: after this many consecutive unacknowledged exchanges a robot is sent zero speeds
            (not its latched command) until it acknowledges again, so the first packet that reaches it
            stops it (0 = never).
    """

    def __init__(
        self,
        transport: Transport,
        addresses: Sequence[int],
        *,
        period: float = 0.004,
        usb_timeout_ms: int = 20,
        window: int = 50,
        clock: Callable[[], float] = time.monotonic,
        hold_zero_after: int = 5,
    ) -> None:
        if not (isinstance(hold_zero_after, int) and hold_zero_after >= 0):
            raise ValueError(f"`hold_zero_after` must be an integer ≥ 0, got {hold_zero_after!r}")
        self.hold_zero_after = hold_zero_after
        if not addresses:
            raise ValueError("`addresses` must list at least one robot")
        if len(set(addresses)) != len(addresses):
            raise ValueError(f"robot addresses must be unique, got {list(addresses)}")
        if not (isinstance(period, int | float) and period >= 0.004):
            raise ValueError(f"radio `period` must be ≥ 0.004 s (base-station cadence), got {period!r}")
        self.transport = transport
        self.addresses = tuple(int(a) for a in addresses)
        self.period = float(period)
        self.usb_timeout_ms = usb_timeout_ms
        self.clock = clock
        self._slots = {a: _Slot(a, window) for a in self.addresses}
        for a in self.addresses:
            RobotCommand(a)  # validates the address range
        self._lock = threading.Lock()
        self._payload_id = 0
        self._group = 0
        self._worker = Worker(self._run, name="elisa3-radio")
        self._running = self._worker.keep_running
        self.exchanges = 0
        self.errors: collections.deque[str] = collections.deque(maxlen=20)
        self.late = 0  # exchanges that started more than one period late
        #: clock times at which the last writes returned (the thread paces from these, so the base station
        #: sees ≥ ``period`` between two packets even when the thread is preempted mid-exchange)
        self.write_times: collections.deque[float] = collections.deque([-math.inf], maxlen=1000)

    # ---------------------------------------------------------------- commands
    @property
    def groups(self) -> int:
        """Number of packets in one full cycle: ``ceil(N / 4)``."""
        return -(-len(self.addresses) // ROBOTS_PER_PACKET)

    def set_command(self, address: int, **fields: object) -> None:
        """Update fields of the latched command of robot ``address`` (``left``, ``right`` [m/s], LEDs...)."""
        with self._lock:
            slot = self._slot(address)
            slot.command = dataclasses.replace(slot.command, **fields)  # type: ignore[arg-type]

    def set_speeds(self, speeds: Mapping[int, tuple[float, float]]) -> None:
        """Set (left, right) [m/s] of several robots at once (atomically for the transfer thread)."""
        with self._lock:
            for address, (left, right) in speeds.items():
                slot = self._slot(address)
                slot.command = dataclasses.replace(slot.command, left=float(left), right=float(right))

    def command(self, address: int) -> RobotCommand:
        """The latched command of robot ``address``."""
        with self._lock:
            return self._slot(address).command

    def mark(self) -> None:
        """Reset every robot's 'sent since mark' counter (see :meth:`sent_since_mark`)."""
        with self._lock:
            for slot in self._slots.values():
                slot.sent_since_mark = 0

    def sent_since_mark(self, address: int) -> int:
        """Packets carrying robot ``address`` sent since the last :meth:`mark`."""
        with self._lock:
            return self._slot(address).sent_since_mark

    # ------------------------------------------------------------------- state
    def state(self, address: int) -> RobotState:
        """Latest decoded sensor state of robot ``address`` (never blocks on the radio)."""
        with self._lock:
            return self._slot(address).state

    def odometry_history(self, address: int) -> list[tuple[float, int, int]]:
        """Recent packet-7 samples of robot ``address``: (receive time [s], left, right wheel distance [mm])."""
        with self._lock:
            return list(self._slot(address).odometry_history)

    def stats(self, address: int) -> LinkStats:
        """Link statistics of robot ``address``."""
        with self._lock:
            s = self._slot(address)
            ratio = sum(s.history) / len(s.history) if s.history else 0.0
            speeds = {s.confirmed} | s.unconfirmed if s.confirmed is not None else s.unconfirmed | {(0x80, 0x80)}
            moving = any(b & 0x7F for pair in speeds for b in pair)
            confirmed = None if s.confirmed is None else (decode_speed(s.confirmed[0]), decode_speed(s.confirmed[1]))
            return LinkStats(
                address, s.sent, s.acked, s.no_ack, s.failed, s.consecutive_failures,
                s.state.last_ack_time, ratio, dict(s.packets), s.empty_acks, moving, confirmed, s.holding_zero,
            )  # fmt: skip

    def reset_odometry(self, address: int, *, sends: int = 3) -> None:
        """Reset robot ``address``'s on-board odometry: the next ``sends`` packets carry flags0 bit 4, on
        which the firmware runs ``calibrateSensors(); resetOdometry();`` (GCtronic's library sends it 3
        times). This also recalibrates the proximity, ground and accelerometer offsets, so call it with the
        robot standing still on the floor, away from obstacles. Odometry packets computed before the reset
        are discarded and θ is unwrapped from zero again."""
        with self._lock:
            slot = self._slot(address)
            slot.reset_sends = max(1, int(sends))

    def _slot(self, address: int) -> _Slot:
        try:
            return self._slots[address]
        except KeyError:
            raise KeyError(f"robot address {address} is not on this link (known: {list(self.addresses)})") from None

    # ---------------------------------------------------------------- exchange
    def exchange(self) -> tuple[ReplyBlock, ...]:
        """One write/read with the base station for the current group; advances group and payload id.

        Raises ``DriverError`` if the transport fails (the thread records it and keeps going).
        """
        with self._lock:
            group_addresses = self.addresses[self._group * 4 : self._group * 4 + 4]
            commands = [self._outgoing(self._slots[a]) for a in group_addresses]
            packet = encode_packet(commands, self._payload_id)
            speed_bytes = [
                (0x00, 0x00) if c.sleep else (encode_speed(c.left), encode_speed(c.right)) for c in commands
            ]
            self._payload_id = (self._payload_id + 1) & 0xFF
            self._group = (self._group + 1) % self.groups
        try:
            try:
                written = self.transport.write(ENDPOINT_OUT, packet, self.usb_timeout_ms)
            finally:  # stamped when the write returned: pacing from here keeps ≥ period at the device too
                self.write_times.append(self.clock())
            if written is not None and written != len(packet):
                raise DriverError(f"short USB write to the base station: {written} of {len(packet)} bytes")
            raw = self.transport.read(ENDPOINT_IN, REPLY_SIZE, self.usb_timeout_ms)
        except DriverError:
            raise
        except Exception as exc:  # usb.core.USBError and friends
            raise DriverError(f"USB transfer with the base station failed: {exc}") from exc
        try:
            replies = decode_reply(bytes(raw))
        except (ValueError, TypeError) as exc:  # a short or garbled reply is a link fault, not a crash
            raise DriverError(f"bad reply from the base station: {exc}") from exc
        now = self.clock()
        with self._lock:
            self.exchanges += 1
            for k, address in enumerate(group_addresses):
                self._apply(self._slots[address], replies[k], now, speed_bytes[k])
        return replies

    def _outgoing(self, slot: _Slot) -> RobotCommand:
        """What goes into the packet for ``slot`` now (called under the lock)."""
        cmd = slot.command
        if self.hold_zero_after and slot.consecutive_failures >= self.hold_zero_after and not cmd.sleep:
            slot.holding_zero = True
            cmd = dataclasses.replace(cmd, left=0.0, right=0.0)
        else:
            slot.holding_zero = False
        if slot.reset_sends > 0:
            slot.reset_sends -= 1
            cmd = dataclasses.replace(cmd, flags0=cmd.flags0 | FLAG_CALIBRATE, sleep=False)
            if slot.reset_sends == 0:  # the last flagged packet: unwrap from zero again
                slot.theta_prev = None
                slot.theta_counts = 0
                slot.odometry_history.clear()
                slot.state = dataclasses.replace(slot.state, odometry=None, odometry_time=None, odometry_pose=None)
            slot.discard_odometry = 2  # the replies to this packet and to the next were computed before it
        return cmd

    def _apply(self, slot: _Slot, reply: ReplyBlock, now: float, speeds: tuple[int, int] = (0x80, 0x80)) -> None:
        slot.sent += 1
        slot.sent_since_mark += 1
        ok = reply.acked
        slot.history.append(ok)
        if not ok:
            slot.consecutive_failures += 1
            slot.unconfirmed.add(speeds)  # may or may not have reached the robot
            if reply.status == STATUS_FAILED:
                slot.failed += 1
            elif reply.status == STATUS_ACK:
                slot.empty_acks += 1
            else:
                slot.no_ack += 1
            return
        slot.acked += 1
        slot.consecutive_failures = 0
        slot.confirmed = speeds  # an ack payload comes back only with the ack of this very packet
        slot.unconfirmed.clear()
        st = dataclasses.replace(slot.state, last_ack_time=now)
        skip_odometry = slot.discard_odometry > 0
        if skip_odometry:
            slot.discard_odometry -= 1
        p = reply.packet
        if p is not None:
            slot.packets[p.ID] = slot.packets.get(p.ID, 0) + 1
        if isinstance(p, ProximityPacket):
            for idx, v in zip((0, 1, 2, 3, 5, 6, 7), p.proximity, strict=True):
                slot.prox[idx] = v
            st = dataclasses.replace(st, proximity=tuple(slot.prox), flags=p.flags)
        elif isinstance(p, GroundPacket):
            slot.prox[4] = p.proximity4
            acc = st.acceleration or (0, 0, 0)
            st = dataclasses.replace(
                st, proximity=tuple(slot.prox), ground=p.ground, acceleration=(p.acc_x, p.acc_y, acc[2])
            )
        elif isinstance(p, AmbientPacket):
            for idx, v in zip((0, 1, 2, 3, 5, 6, 7), p.ambient, strict=True):
                slot.ambient[idx] = v
            st = dataclasses.replace(st, ambient=tuple(slot.ambient), selector=p.selector)
        elif isinstance(p, AmbientGroundPacket):
            slot.ambient[4] = p.ambient4
            acc = st.acceleration or (0, 0, 0)
            st = dataclasses.replace(
                st, ambient=tuple(slot.ambient), ambient_ground=p.ambient_ground,
                acceleration=(acc[0], acc[1], p.acc_z), battery_adc=p.battery_adc, battery_time=now,
                heading_deg=p.heading_deg,
            )  # fmt: skip
        elif isinstance(p, OdometryPacket) and not skip_odometry:
            raw = p.theta_raw
            if slot.theta_prev is None:
                slot.theta_counts = raw
            else:  # consecutive samples differ by far less than half the int16 range (57 rad)
                slot.theta_counts += ((raw - slot.theta_prev + 32768) & 0xFFFF) - 32768
            slot.theta_prev = raw
            pose = (p.x_mm / 1000.0, p.y_mm / 1000.0, slot.theta_counts / THETA_COUNTS_PER_RAD)
            st = dataclasses.replace(st, odometry=p, odometry_time=now, odometry_pose=pose, gyro_z=p.gyro_z)
            slot.odometry_history.append((now, p.left_mm, p.right_mm))
        slot.state = st

    # ------------------------------------------------------------------ thread
    def start(self) -> None:
        """Start the transfer thread (idempotent)."""
        self._worker.start()

    def _run(self) -> None:
        next_t = self.clock()
        while self._running.is_set():
            now = self.clock()
            if now - next_t > self.period:
                self.late += 1
                next_t = now  # don't burst to catch up: the base station needs ≥ 4 ms between packets
            try:
                self.exchange()
            except DriverError as exc:
                self.errors.append(str(exc))
            # ≥ one period between two packets even when this one started late
            next_t = max(next_t + self.period, self.write_times[-1] + self.period)
            delay = next_t - self.clock()
            if delay > 0:
                time.sleep(delay)

    def stop(self) -> None:
        """Stop the transfer thread (after its current exchange)."""
        self._worker.stop(timeout=1.0)

    @property
    def running(self) -> bool:
        """Whether the transfer thread is alive."""
        return self._worker.alive
