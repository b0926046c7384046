"""Elisa-3 radio packets against byte strings worked out by hand from the documented layout."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hiercon_mj.drivers.radio import (
    FLAG_BACK_IR,
    FLAG_FRONT_IR,
    PACKET_SIZE,
    AmbientGroundPacket,
    OdometryPacket,
    ProximityPacket,
    RadioLink,
    ReplyBlock,
    RobotCommand,
    battery_fraction,
    decode_packet,
    decode_reply,
    decode_speed,
    encode_packet,
    encode_reply,
    encode_speed,
)


@pytest.mark.parametrize(
    ("speed", "byte"),
    [
        (0.0, 0x80),  # zero: forward bit, magnitude 0 (as GCtronic's library sends it)
        (-0.0, 0x80),
        (0.1, 0x80 | 20),  # 0.1 / 0.005 = 20
        (-0.1, 20),  # backward: bit 7 clear
        (-0.25, 50),
        (0.0024, 0x80),  # rounds to 0
        (0.0025, 0x81),  # half a unit rounds away from zero
        (-0.0025, 0x01),
        (0.635, 0xFF),  # 127 units
        (0.64, 0xFF),  # saturated
        (1.0, 0xFF),
        (-1.0, 0x7F),
        (-100.0, 0x7F),
    ],
)
def test_speed_byte(speed: float, byte: int) -> None:
    assert encode_speed(speed) == byte


def test_speed_byte_rejects_nan() -> None:
    with pytest.raises(ValueError, match="finite"):
        encode_speed(math.nan)


@given(st.floats(-0.635, 0.635))
def test_speed_roundtrip_within_half_unit(v: float) -> None:
    assert abs(decode_speed(encode_speed(v)) - v) <= 0.0025 + 1e-12


def test_command_packet_by_hand() -> None:
    cmd = RobotCommand(
        3656, left=0.1, right=-0.25, red=10, green=20, blue=30, green_leds=0xA5, flags0=FLAG_FRONT_IR | FLAG_BACK_IR
    )
    packet = encode_packet([cmd], payload_id=7)
    # address 3656 = 0x0E48; block: R B G flags0 right left leds flags1 id 0 0 0 0 addrH addrL
    block = bytes([10, 30, 20, 0x03, 0x32, 0x94, 0xA5, 0x00, 0x07, 0, 0, 0, 0, 0x0E, 0x48])
    unused = bytes([0, 0, 0, 0, 0x80, 0x80, 0, 0, 7, 0, 0, 0, 0, 0, 0])  # address 0, speed(0), payload id
    assert packet == b"\x27" + block + unused * 3 + bytes(3)  # bytes 61..63: unused, usb_send writes 64
    assert len(packet) == PACKET_SIZE == 64
    decoded = decode_packet(packet)
    assert decoded[1:] == (None, None, None)
    b = decoded[0]
    assert (b.address, b.red, b.blue, b.green, b.flags0, b.green_leds, b.payload_id) == (3656, 10, 30, 20, 3, 0xA5, 7)
    assert b.left == pytest.approx(0.1) and b.right == pytest.approx(-0.25)


def test_four_robots_in_one_packet() -> None:
    cmds = [RobotCommand(a, left=-0.005 * a, right=0.005 * a) for a in (1, 2, 3, 0x0102)]
    packet = encode_packet(cmds, payload_id=255)
    for k, a in enumerate((1, 2, 3, 0x0102)):
        base = 1 + 15 * k
        mag = a & 0x7F if a < 128 else 127
        assert packet[base + 4] == 0x80 | mag  # right forward
        assert packet[base + 5] == mag  # left backward
        assert packet[base + 8] == 255
        assert packet[base + 13] == a >> 8 and packet[base + 14] == a & 0xFF


def test_packet_validation() -> None:
    with pytest.raises(ValueError, match="at most 4"):
        encode_packet([RobotCommand(1)] * 5, 0)
    with pytest.raises(ValueError, match="payload_id"):
        encode_packet([RobotCommand(1)], 256)
    with pytest.raises(ValueError, match="address"):
        RobotCommand(0)
    with pytest.raises(ValueError, match="red"):
        RobotCommand(1, red=101)
    with pytest.raises(ValueError, match="64"):
        decode_packet(bytes(61))


def test_reply_by_hand() -> None:
    raw = bytes(
        [7, 0xE8, 0x03, 0, 0, 0xFE, 0xFF, 0xFF, 0xFF, 0x84, 0x03, 0x6A, 0xFF, 0x2C, 0x01, 0]  # odometry
        + [2] + [0] * 15  # transfer failed
        + [6, 5, 0, 1, 0, 2, 0, 3, 0, 4, 0, 0xC0, 0xFF, 0x59, 0x03, 0]  # ambient ground + battery
        + [3, 1, 0, 2, 0, 3, 0, 4, 0, 5, 0, 6, 0, 7, 0, 0x05]  # proximity + flags
    )
    blocks = decode_reply(raw)
    odo = blocks[0].packet
    assert isinstance(odo, OdometryPacket)
    assert (odo.left_mm, odo.right_mm, odo.theta_raw, odo.x_mm, odo.y_mm) == (1000, -2, 900, -150, 300)
    assert odo.pose == pytest.approx((-0.15, 0.3, 900 / 573))  # firmware: θ · 573
    assert blocks[1].status == 2 and blocks[1].packet is None and not blocks[1].acked
    amb = blocks[2].packet
    assert isinstance(amb, AmbientGroundPacket)
    assert (amb.ambient4, amb.ambient_ground, amb.acc_z, amb.battery_adc) == (5, (1, 2, 3, 4), -64, 857)
    assert battery_fraction(amb.battery_adc) == pytest.approx(0.5)
    prox = blocks[3].packet
    assert isinstance(prox, ProximityPacket) and prox.proximity == (1, 2, 3, 4, 5, 6, 7) and prox.flags == 5
    assert encode_reply(blocks) == raw


def test_battery_fraction_limits() -> None:
    assert battery_fraction(1000) == 1.0 and battery_fraction(700) == 0.0
    assert battery_fraction(934) == 1.0 and battery_fraction(780) == 0.0


class _RecordingTransport:
    """Records packets; every robot acks with packet 6 (battery ADC = 800 + address)."""

    def __init__(self, answer: str = "ack") -> None:
        self.packets: list[bytes] = []
        self.answer = answer

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        assert endpoint == 0x01
        self.packets.append(bytes(data))
        return len(data)

    def read(self, endpoint: int, size: int, timeout: int | None = None) -> bytes:
        assert endpoint == 0x81 and size == 64
        blocks = []
        for b in decode_packet(self.packets[-1]):
            if b is None:
                blocks.append(0)
            elif self.answer == "fail":
                blocks.append(2)
            else:
                blocks.append(ReplyBlock(6, AmbientGroundPacket(0, (0, 0, 0, 0), 64, 800 + b.address)))
        return encode_reply(blocks)


def test_payload_id_wraps_after_255() -> None:
    tr = _RecordingTransport()
    link = RadioLink(tr, [3656])
    for _ in range(258):
        link.exchange()
    ids = [p[9] for p in tr.packets]
    assert ids[:3] == [0, 1, 2] and ids[255] == 255 and ids[256:] == [0, 1]


def test_groups_of_four_cycled() -> None:
    tr = _RecordingTransport()
    addrs = [11, 12, 13, 14, 15, 16]
    link = RadioLink(tr, addrs)
    link.set_speeds({15: (0.1, -0.1)})
    assert link.groups == 2
    for _ in range(4):
        link.exchange()

    def addresses(p: bytes) -> list[int]:
        return [(p[1 + 15 * k + 13] << 8) | p[1 + 15 * k + 14] for k in range(4)]

    assert addresses(tr.packets[0]) == [11, 12, 13, 14]
    assert addresses(tr.packets[1]) == [15, 16, 0, 0]
    unused = bytes([0, 0, 0, 0, 0x80, 0x80, 0, 0, 1, 0, 0, 0, 0, 0, 0])  # as elisa3-lib.c fills a free slot
    assert tr.packets[1][31:] == unused * 2 + bytes(3)
    assert addresses(tr.packets[2]) == [11, 12, 13, 14]
    assert tr.packets[1][1 + 5] == 0x80 | 20 and tr.packets[1][1 + 4] == 20  # left fwd, right back
    # every robot acked twice, battery decoded from its own block
    for a in addrs:
        s = link.stats(a)
        assert (s.sent, s.acked, s.ack_ratio) == (2, 2, 1.0)
        assert link.state(a).battery_adc == 800 + a


def test_link_stats_count_failures() -> None:
    tr = _RecordingTransport(answer="fail")
    link = RadioLink(tr, [7])
    for _ in range(5):
        link.exchange()
    s = link.stats(7)
    assert (s.sent, s.acked, s.failed, s.consecutive_failures, s.ack_ratio) == (5, 0, 5, 5, 0.0)
    assert link.state(7).last_ack_time is None


def test_transfer_thread_keeps_cadence() -> None:
    tr = _RecordingTransport()
    link = RadioLink(tr, [1, 2, 3, 4, 5])
    link.start()
    import time

    time.sleep(0.3)
    link.stop()
    t = list(link.write_times)[1:]
    gaps = [b - a for a, b in itertools.pairwise(t)]
    assert len(gaps) > 20
    assert min(gaps) >= 0.004 - 1e-9  # never two packets closer than 4 ms
    assert link.stats(5).sent >= len(t) // 2 - 1  # the second group gets every other packet


def test_link_rejects_bad_setup() -> None:
    with pytest.raises(ValueError, match="unique"):
        RadioLink(_RecordingTransport(), [1, 1])
    with pytest.raises(ValueError, match=r"0\.004"):
        RadioLink(_RecordingTransport(), [1], period=0.001)
    with pytest.raises(KeyError, match="not on this link"):
        RadioLink(_RecordingTransport(), [1]).state(2)
