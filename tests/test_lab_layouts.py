"""Every field of the Elisa-3 radio layouts, byte by byte, in both directions, client and emulator.

Expected bytes are written here by hand from the published offsets (GCtronic ``elisa3-lib.c`` /
``usb-comm.c`` / firmware ``mirf.c``, as tabulated in ``hiercon_mj.drivers.emulators.layouts``); the
client (``hiercon_mj.drivers.radio``) and the emulator (``emulators.base_station``) are each checked
against them, so they cannot agree on a shared mistake.
"""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.emulators.base_station import EmulatedBaseStation, EmulatorUsbError, firmware_speed
from hiercon_mj.drivers.emulators.layouts import (
    ELISA3_COMMAND_BLOCK,
    ELISA3_REPLY_PACKETS,
    Field,
    pack_fields,
    unpack_fields,
)
from hiercon_mj.drivers.radio import (
    FLAG_CALIBRATE,
    AmbientGroundPacket,
    GroundPacket,
    OdometryPacket,
    ProximityPacket,
    RadioLink,
    RobotCommand,
    decode_packet,
    decode_reply,
    encode_packet,
)

# ------------------------------------------------------------------------------------------ command side
#: field → (RobotCommand keyword, value given, byte expected); speeds: 0.1 m/s = 20 units, forward bit
COMMAND_VALUES = {
    "red": ("red", 77, 77),
    "blue": ("blue", 55, 55),
    "green": ("green", 33, 33),
    "flags0": ("flags0", 0xC7, 0xC7),  # every bit but sleep (3) and calibrate (4)
    "right": ("right", -0.1, 20),  # backward: bit 7 clear
    "left": ("left", 0.1, 0x80 | 20),
    "green_leds": ("green_leds", 0x5A, 0x5A),
    "flags1": ("flags1", 0x01, 0x01),
}


def _transfer(k: int, address: int, payload_id: int, extra: dict[int, int]) -> bytes:
    """A 64-byte transfer by hand: 0x27, robot ``k``'s block at 1 + 15 k with its speeds at 0x80 (zero); the
    other blocks as elisa3-lib.c's transferData() fills a free slot (address 0, speed(0) = 0x80, payload id)."""
    buf = bytearray(64)
    buf[0] = 0x27
    for j in range(4):
        buf[1 + 15 * j + 4] = buf[1 + 15 * j + 5] = 0x80
        buf[1 + 15 * j + 8] = payload_id
    base = 1 + 15 * k
    buf[base + 4] = buf[base + 5] = 0x80  # elisa3-lib.c speed(0) = 0x80
    buf[base + 8] = payload_id
    buf[base + 13], buf[base + 14] = address >> 8, address & 0xFF
    for off, v in extra.items():
        buf[base + off] = v
    return bytes(buf)


def test_the_table_has_every_published_offset() -> None:
    offsets = {f.name: f.offset for f in ELISA3_COMMAND_BLOCK}
    assert offsets == {
        "red": 0, "blue": 1, "green": 2, "flags0": 3, "right": 4, "left": 5, "green_leds": 6, "flags1": 7,
        "payload_id": 8, "address_high": 13, "address_low": 14,
    }  # fmt: skip


@pytest.mark.parametrize("k", range(4))
@pytest.mark.parametrize("name", list(COMMAND_VALUES))
def test_command_field_byte_by_byte(name: str, k: int) -> None:
    kw, value, byte = COMMAND_VALUES[name]
    off = next(f.offset for f in ELISA3_COMMAND_BLOCK if f.name == name)
    address = 0x0E48 + k
    expect = _transfer(k, address, 9, {off: byte})
    cmds: list[RobotCommand | None] = [None] * 4
    cmds[k] = RobotCommand(address, **{kw: value})
    got = encode_packet(cmds, 9)
    assert len(got) == 64 and got == expect  # client → bytes
    blocks = decode_packet(expect)  # bytes → client
    assert [b is None for b in blocks] == [i != k for i in range(4)]
    b = blocks[k]
    assert b.address == address and b.payload_id == 9
    decoded = {"right": b.right_byte, "left": b.left_byte}.get(name, getattr(b, name, None))
    assert decoded == byte
    fields = unpack_fields(ELISA3_COMMAND_BLOCK, expect, base=1 + 15 * k)  # bytes → table
    assert fields[name] == byte


def test_sleep_block_is_the_one_the_firmware_sleeps_on() -> None:
    got = encode_packet([RobotCommand(3001, left=0.3, right=0.3, red=50, sleep=True)], 4)
    # mirf.c: rfData[0..5] == 0, 0, 0, 0x08, 0, 0 — speeds 0x00, not 0x80
    assert got[1:7] == bytes([0, 0, 0, 0x08, 0, 0])
    assert got == _transfer(0, 3001, 4, {3: 0x08, 4: 0x00, 5: 0x00})
    assert decode_packet(got)[0].sleep
    assert not decode_packet(encode_packet([RobotCommand(3001)], 4))[0].sleep
    with pytest.raises(ValueError, match="sleep=True"):
        RobotCommand(3001, flags0=0x08)


def test_usb_transfer_is_64_bytes_and_the_emulator_wants_64() -> None:
    st = EmulatedBaseStation(_StubPlant(["a"]), {3001: "a"})
    assert len(encode_packet([RobotCommand(3001)], 0)) == 64  # usb-comm.c: libusb_bulk_transfer(..., 64, ...)
    with pytest.raises(EmulatorUsbError, match="64"):
        st.write(0x01, encode_packet([RobotCommand(3001)], 0)[:61])
    assert st.write(0x01, encode_packet([RobotCommand(3001)], 0)) == 64


# ------------------------------------------------------------------------------------------- reply side
def _block(pid: int, values: dict[int, tuple[str, int]]) -> bytes:
    """A 16-byte reply block by hand: status byte, then little-endian values at their offsets."""
    buf = bytearray(16)
    buf[0] = pid
    for off, (fmt, v) in values.items():
        n = struct.calcsize("<" + fmt)
        buf[off : off + n] = (v & ((1 << (8 * n)) - 1)).to_bytes(n, "little")
    return bytes(buf)


#: packet id → field name → (a value, how the client exposes it)
REPLY_CASES = {
    3: {**{f"prox{i}": (-6 - i, lambda p, i=k: p.proximity[i]) for k, i in enumerate((0, 1, 2, 3, 5, 6, 7))},
        "flags": (5, lambda p: p.flags)},
    4: {"prox4": (-300, lambda p: p.proximity4),
        **{f"ground{i}": (-10 * (i + 1), lambda p, i=i: p.ground[i]) for i in range(4)},
        "acc_x": (-64, lambda p: p.acc_x), "acc_y": (63, lambda p: p.acc_y), "tv_remote": (12, lambda p: p.tv_remote)},
    5: {**{f"ambient{i}": (-(i + 2), lambda p, i=k: p.ambient[i]) for k, i in enumerate((0, 1, 2, 3, 5, 6, 7))},
        "selector": (8, lambda p: p.selector)},
    6: {"ambient4": (-1, lambda p: p.ambient4),
        **{f"ambient_ground{i}": (-(i + 7), lambda p, i=i: p.ambient_ground[i]) for i in range(4)},
        "acc_z": (-64, lambda p: p.acc_z), "battery": (857, lambda p: p.battery_adc),
        "heading_half_deg": (135, lambda p: p.heading_raw)},
    7: {"left_mm": (-100_000, lambda p: p.left_mm), "right_mm": (2_000_000, lambda p: p.right_mm),
        "theta": (-30_000, lambda p: p.theta_raw), "x_mm": (-1234, lambda p: p.x_mm), "y_mm": (4321, lambda p: p.y_mm),
        "gyro_z": (-100, lambda p: p.gyro_raw)},
}  # fmt: skip
_FMT = {pid: {f.name: (f.offset, f.fmt) for f in table} for pid, table in ELISA3_REPLY_PACKETS.items()}


@pytest.mark.parametrize(("pid", "name"), [(p, n) for p, c in REPLY_CASES.items() for n in c])
def test_reply_field_byte_by_byte(pid: int, name: str) -> None:
    value, read = REPLY_CASES[pid][name]
    off, fmt = _FMT[pid][name]
    block = _block(pid, {off: (fmt, value)})
    for k in range(4):
        raw = bytes(16 * k) + block + bytes(16 * (3 - k))
        rb = decode_reply(raw)[k]
        assert rb.status == pid and rb.acked
        assert read(rb.packet) == value  # bytes → client, signed as the firmware's int
        assert rb.packet.pack() == block[1:]  # client → bytes
    assert bytes(pack_fields(ELISA3_REPLY_PACKETS[pid], {"status": pid, name: value}, 16)) == block  # table


def test_negative_proximity_reads_negative() -> None:
    # proximityResult is an int: -6 is sent as FA FF and must not read 65530
    p = decode_reply(bytes([3, 0xFA, 0xFF]) + bytes(13) + bytes(48))[0].packet
    assert isinstance(p, ProximityPacket) and p.proximity[0] == -6
    g = decode_reply(bytes([4, 0, 0, 0xFA, 0xFF]) + bytes(11) + bytes(48))[0].packet
    assert isinstance(g, GroundPacket) and g.ground[0] == -6


def test_byte_15_of_packets_6_and_7() -> None:
    amb = decode_reply(_block(6, {15: ("B", 135)}) + bytes(48))[0].packet
    assert isinstance(amb, AmbientGroundPacket) and amb.heading_deg == 270.0  # elisa3-lib.c: byte << 1
    odo = decode_reply(_block(7, {15: ("b", -100)}) + bytes(48))[0].packet
    assert isinstance(odo, OdometryPacket)
    # mirf.c: gyroZ >> 6, 15.625 mdps per LSB → 1 °/s per count
    assert odo.gyro_z == pytest.approx(math.radians(-100.0))


@pytest.mark.parametrize("status", [0, 1, 2])
def test_status_up_to_2_is_an_error_as_in_gctronics_library(status: int) -> None:
    tr = _ScriptedTransport([bytes([status]) + bytes(63)] * 3)
    link = RadioLink(tr, [3001], hold_zero_after=0)
    for _ in range(3):
        link.exchange()
    s = link.stats(3001)
    assert (s.acked, s.sent, s.ack_ratio) == (0, 3, 0.0)
    assert link.state(3001).last_ack_time is None
    assert (s.no_ack, s.empty_acks, s.failed) == {0: (3, 0, 0), 1: (0, 3, 0), 2: (0, 0, 3)}[status]


# -------------------------------------------------------------------------------- odometry θ over turns
def _theta_bytes(theta: float) -> int:
    """mirf.c: (signed int)(lastTheta*573.0) on a 16-bit int: truncation, then the low 16 bits."""
    v = int(theta * 573.0) & 0xFFFF
    return v - 0x10000 if v & 0x8000 else v


def test_heading_is_unwrapped_past_the_int16_range() -> None:
    thetas = np.arange(0.0, 130.0, 0.9)  # 20 turns since power-on, a sample every 0.9 rad
    replies = [_block(7, {9: ("h", _theta_bytes(t))}) + bytes(48) for t in thetas]
    link = RadioLink(_ScriptedTransport(replies), [3001])
    for t in thetas:
        link.exchange()
        got = link.state(3001).odometry_pose[2]
        assert got == pytest.approx(t, abs=1.0 / 573 + 1e-9)  # within one count, 114 rad and beyond
    # the packet alone is off by 65536 / 573 rad past 57.2 rad: what the old decoding showed
    last = OdometryPacket.unpack(replies[-1][1:16])
    assert abs(last.pose[2] - thetas[-1]) == pytest.approx(65536 / 573, abs=0.01)


def test_odometry_reset_flag_and_discarded_packets() -> None:
    replies = [_block(7, {9: ("h", 5000)}) + bytes(48)] * 10
    tr = _ScriptedTransport(replies)
    link = RadioLink(tr, [3001])
    link.exchange()
    assert link.state(3001).odometry_pose is not None
    link.reset_odometry(3001)
    for _ in range(3):
        link.exchange()
        assert tr.written[-1][1 + 3] & FLAG_CALIBRATE  # flags0 bit 4 → calibrateSensors(); resetOdometry()
    assert link.state(3001).odometry_pose is None  # the replies so far were computed before the reset
    link.exchange()
    assert not tr.written[-1][1 + 3] & FLAG_CALIBRATE
    assert link.state(3001).odometry_pose is None  # ... and this one's payload was preloaded before it
    link.exchange()
    assert link.state(3001).odometry_pose[2] == pytest.approx(5000 / 573)


# ---------------------------------------------------------------------------------------- the emulator
class _StubPlant:
    """The plant interface the emulated base station uses, with a settable firmware odometry."""

    real_time_factor = 1.0

    def __init__(self, names: list[str]) -> None:
        self.robot_names = tuple(names)
        self.t = 0.0
        self.commands: dict[str, WheelSpeeds] = {}
        self.odom = {n: np.zeros(3) for n in names}
        self.wheels = {n: np.zeros(2) for n in names}
        self.resets: list[str] = []

    def clock(self) -> float:
        return self.t

    def command(self, name: str, speeds: WheelSpeeds) -> None:
        self.commands[name] = speeds

    def reset_odometry(self, name: str) -> None:
        self.resets.append(name)
        self.odom[name] = np.zeros(3)

    def firmware_odometry(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self.odom[name].copy(), self.wheels[name].copy()

    def true_pose(self, name: str) -> np.ndarray:
        return self.odom[name].copy()

    def observation(self) -> object:
        class _R:
            wheel_speeds = (0.0, 0.0)

        return SimpleNamespace(robots={n: _R() for n in self.robot_names})


def _write(st: EmulatedBaseStation, buf: bytes) -> bytes:
    st.write(0x01, buf)
    return bytes(st.read(0x81, 64))


def test_emulator_reads_every_command_field_from_the_table() -> None:
    plant = _StubPlant(["a"])
    st = EmulatedBaseStation(plant, {0x0E48: "a"})
    # bytes by hand: right backward 20 units, left forward 20 units (mirf.c: rfData[4] right, [5] left)
    _write(st, _transfer(2, 0x0E48, 1, {4: 20, 5: 0x80 | 20}))
    assert plant.commands["a"] == WheelSpeeds(0.1, -0.1)
    assert st.speed_bytes(0x0E48) == (20, 0x80 | 20)
    # identical payload: not delivered again (hence the rolling payload id)
    plant.commands.clear()
    _write(st, _transfer(2, 0x0E48, 1, {4: 0x80 | 3, 5: 0x80 | 20}))
    assert plant.commands["a"] == WheelSpeeds(0.1, 0.015)
    _write(st, _transfer(2, 0x0E48, 1, {4: 0x80 | 3, 5: 0x80 | 20}))
    assert st.duplicates == 1
    # calibrate bit resets the odometry; the sleep block puts it to sleep (then it does not answer)
    _write(st, _transfer(2, 0x0E48, 2, {3: 0x10}))
    assert plant.resets == ["a"]
    reply = _write(st, _transfer(2, 0x0E48, 3, {3: 0x08, 4: 0, 5: 0}))
    assert st.sleeps[0x0E48] == 1 and plant.commands["a"] == WheelSpeeds(0.0, 0.0)
    reply = _write(st, _transfer(2, 0x0E48, 4, {}))
    assert reply[32] == 2  # asleep: transfer failed
    # speeds 0x80 with the sleep flag (what the project used to send) do not sleep
    st2 = EmulatedBaseStation(_StubPlant(["a"]), {3001: "a"})
    _write(st2, _transfer(0, 3001, 1, {3: 0x08}))
    assert st2.sleeps[3001] == 0


def test_emulator_reply_pipeline_and_packet_7_bytes() -> None:
    plant = _StubPlant(["a"])
    st = EmulatedBaseStation(plant, {3001: "a"}, imu={"a"})
    plant.odom["a"] = np.array([-0.0125, 0.5, 60.0])  # θ never wrapped by the firmware
    plant.wheels["a"] = np.array([-1.2345, 3.0])
    replies = [_write(st, _transfer(0, 3001, i, {})) for i in range(7)]
    assert replies[0][0] == 1  # first ack: nothing preloaded yet (status 1)
    assert [r[0] for r in replies[1:]] == [3, 4, 5, 6, 7, 3]  # the rotation, one packet behind
    seven = replies[5][:16]
    expect = _block(7, {1: ("i", -1234), 5: ("i", 3000), 9: ("h", _theta_bytes(60.0)), 11: ("h", -12), 13: ("h", 500)})
    assert seven == expect  # C casts: truncation toward zero; the int16 store wraps
    assert unpack_fields(ELISA3_REPLY_PACKETS[7], seven)["theta"] == int(60 * 573) - 65536
    six = replies[4][:16]
    assert six[13] | (six[14] << 8) == 900 and six[11] == 64  # battery ADC, acc z = 1 g


def test_emulator_unknown_and_unreachable_and_ack_loss() -> None:
    st = EmulatedBaseStation(_StubPlant(["a", "b"]), {3001: "a", 3002: "b"})
    st.unreachable.add(3002)
    buf = bytearray(_transfer(0, 3001, 1, {}))
    buf[16], buf[17], buf[18 + 1] = 0x80, 0x80, 0  # block 1 at 16: speeds, address below
    buf[1 + 15 + 13], buf[1 + 15 + 14] = 3002 >> 8, 3002 & 0xFF
    buf[1 + 30 + 13], buf[1 + 30 + 14] = 0x12, 0x34  # nobody
    reply = _write(st, bytes(buf))
    assert (reply[16], reply[32], reply[48]) == (2, 2, 0)  # unreachable, unknown, unused
    st.ack_loss.add(3001)
    assert _write(st, _transfer(0, 3001, 2, {}))[0] == 0


def test_table_fields_do_not_overlap() -> None:
    tables: list[tuple[str, tuple[Field, ...], int]] = [("command", ELISA3_COMMAND_BLOCK, 15)]
    tables += [(f"packet {p}", t, 16) for p, t in ELISA3_REPLY_PACKETS.items()]
    for what, table, size in tables:
        used = [i for f in table for i in range(f.offset, f.offset + f.size)]
        assert len(used) == len(set(used)) and max(used) < size, what


class _ScriptedTransport:
    """Answers each write with the next scripted 64-byte reply (the last one repeats)."""

    def __init__(self, replies: list[bytes]) -> None:
        self.replies = list(replies)
        self.written: list[bytes] = []

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        self.written.append(bytes(data))
        return len(data)

    def read(self, endpoint: int, size: int, timeout: int | None = None) -> bytes:
        return self.replies.pop(0) if len(self.replies) > 1 else self.replies[0]


def test_firmware_speed_matches_the_sign_magnitude_rule() -> None:
    assert firmware_speed(0x80 | 127) == pytest.approx(0.635)
    assert firmware_speed(127) == pytest.approx(-0.635)
    assert firmware_speed(0x80) == 0.0 and firmware_speed(0x00) == 0.0
