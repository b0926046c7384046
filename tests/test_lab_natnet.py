"""NatNet frames built by hand from the protocol, parsed; the client over loopback UDP (unicast and multicast)."""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest

from hiercon_mj.drivers.natnet import (
    MocapConfig,
    MocapTransform,
    NatNetClient,
    RigidBody,
    build_frame,
    build_server_info,
    parse_frame,
    parse_message,
    parse_server_info,
)
from hiercon_mj.errors import DriverError

A = 0.7  # rigid body 1 heading [rad], rotation about the mocap +y (up) axis
RB1 = struct.pack("<i3f4ffh", 1, 0.5, 0.015, -0.25, 0.0, math.sin(A / 2), 0.0, math.cos(A / 2), 0.0003, 0x01)
RB2 = struct.pack("<i3f4ffh", 2, -1.0, 0.02, 0.75, 0.0, 0.0, 0.0, 1.0, 0.0, 0x00)  # tracking lost
RB_SKEL = struct.pack("<i3f4ffh", 99, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0x01)


def _frame(version: tuple[int, int]) -> bytes:
    """A frame of data written out section by section, every section non-empty where it can be."""
    sized = version >= (4, 1)

    def section(count: int, body: bytes) -> bytes:
        return struct.pack("<i", count) + (struct.pack("<i", len(body)) if sized else b"") + body

    out = struct.pack("<i", 42)
    out += section(1, b"r1\0" + struct.pack("<i6f", 2, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6))  # marker set
    out += section(1, struct.pack("<3f", 1.0, 2.0, 3.0))  # legacy marker
    out += section(2, RB1 + RB2)
    out += section(1, struct.pack("<ii", 9, 1) + RB_SKEL)  # skeleton with one bone
    if sized:
        out += section(1, struct.pack("<ii", 5, 0) + struct.pack("<i", 0))  # asset: id, 0 bodies, 0 markers
    out += section(1, struct.pack("<i3ffhf", (1 << 16) | 3, 0.1, 0.2, 0.3, 0.01, 0, 0.0001))  # labelled
    out += section(1, struct.pack("<ii", 5, 2) + struct.pack("<if", 1, 1.5) + struct.pack("<if", 1, 2.5))  # plate
    out += section(0, b"")  # devices
    out += struct.pack("<IId", 0, 0, 12.5) + struct.pack("<QQQ", 1_000_000, 1_400_000, 1_500_000)
    if version[0] >= 4:  # precision timestamp: NatNetClient.py reads it "if major >= 4"
        out += struct.pack("<II", 12, 2**31)
    out += struct.pack("<hi", 0, 0)
    return struct.pack("<HH", 7, len(out)) + out


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)])
def test_hand_built_frame(version: tuple[int, int]) -> None:
    msg = _frame(version)
    message_id, frame = parse_message(msg, version)
    assert message_id == 7
    assert frame.frame_number == 42
    assert [b.id for b in frame.rigid_bodies] == [1, 2]  # the skeleton's bone is not a rigid body
    b1, b2 = frame.rigid_bodies
    assert b1.position == pytest.approx((0.5, 0.015, -0.25))
    assert b1.quaternion == pytest.approx((0.0, math.sin(A / 2), 0.0, math.cos(A / 2)))
    assert b1.tracking_valid and not b2.tracking_valid
    assert frame.timestamp == 12.5
    assert (frame.stamp_mid_exposure, frame.stamp_transmit) == (1_000_000, 1_500_000)
    assert frame.latency(10_000_000) == pytest.approx(0.05)


def test_truncated_frame_is_an_error() -> None:
    payload = _frame((4, 1))[4:]
    with pytest.raises(ValueError, match=r"truncated|exceeds"):
        parse_frame(payload[:30], (4, 1))
    with pytest.raises(ValueError, match="not supported"):
        parse_frame(payload, (2, 9))


def test_builder_matches_the_protocol() -> None:
    bodies = [RigidBody(1, (0.5, 0.015, -0.25), (0.0, math.sin(A / 2), 0.0, math.cos(A / 2)), 0.0003, True)]
    for version in [(3, 0), (4, 1)]:
        msg = build_frame(7, bodies, version=version, timestamp=1.25, stamps=(10, 20, 30))
        sized = version >= (4, 1)
        empty = struct.pack("<ii", 0, 0) if sized else struct.pack("<i", 0)
        expect = struct.pack("<i", 7) + empty + empty
        expect += struct.pack("<i", 1) + (struct.pack("<i", 38) if sized else b"") + RB1
        expect += empty * (5 if sized else 4)
        expect += struct.pack("<IId", 0, 0, 1.25) + struct.pack("<QQQ", 10, 20, 30)
        if version[0] >= 4:
            expect += struct.pack("<II", 1, 2**30)
        expect += struct.pack("<hi", 0, 0)
        assert msg == struct.pack("<HH", 7, len(expect)) + expect
        _, frame = parse_message(msg, version)
        (rb,) = frame.rigid_bodies
        assert rb.id == 1 and rb.tracking_valid and rb.position == pytest.approx(bodies[0].position)


def test_server_info_by_hand() -> None:
    body = b"Motive".ljust(256, b"\0") + bytes([3, 1, 0, 0]) + bytes([4, 1, 0, 0])
    body += struct.pack("<QHB", 10_000_000, 1511, 1) + bytes([239, 255, 42, 99])
    info = parse_server_info(body)
    assert info.name == "Motive" and info.natnet_version == (4, 1, 0, 0) and info.app_version == (3, 1, 0, 0)
    assert (info.clock_frequency, info.data_port, info.multicast, info.multicast_group) == (
        10_000_000, 1511, True, "239.255.42.99",
    )  # fmt: skip
    built = build_server_info(name="Motive", app_version=(3, 1, 0, 0), multicast=True, data_port=1511)
    assert built == struct.pack("<HH", 1, len(body)) + body


def test_transform_y_up_and_inverse() -> None:
    tf = MocapTransform()  # Motive's Y-up
    pose = tf.apply((0.5, 0.015, -0.25), (0.0, math.sin(A / 2), 0.0, math.cos(A / 2)))
    assert pose == pytest.approx((0.5, 0.25, A))
    tf2 = MocapTransform(up_axis="z", yaw=math.pi / 2, translation=(1.0, 2.0), heading_offset=0.1)
    # z-up point (1, 0): rotated by 90° → (0, 1), shifted → (1, 3); heading 0 + 90° + 0.1
    assert tf2.apply((1.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0)) == pytest.approx((1.0, 3.0, math.pi / 2 + 0.1))
    for t in (tf, tf2):
        for p in [(0.3, -0.2, 2.5), (-1.0, 0.4, -3.0)]:
            pos, quat = t.inverse(p)
            assert t.apply(pos, quat) == pytest.approx(p)


def test_client_over_loopback_udp() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    cfg = MocapConfig(
        server_address="127.0.0.1", local_address="127.0.0.1", command_port=server.getsockname()[1],
        data_port=0, rigid_bodies={"r1": 1, "r2": 2},
    )  # fmt: skip
    client = NatNetClient(cfg)
    try:
        client.start()
        data, addr = server.recvfrom(4096)
        assert struct.unpack_from("<H", data)[0] == 0  # connect request
        assert data[4:8] == b"Ping"
        server.sendto(build_server_info(natnet_version=(3, 0, 0, 0), clock_frequency=10_000_000), addr)
        deadline = time.monotonic() + 2.0
        while client.version is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert client.version == (3, 0)
        t_send = time.monotonic()
        server.sendto(_frame((3, 0)), addr)
        while client.latest("r1") is None and time.monotonic() < deadline:
            time.sleep(0.01)
        s1, s2 = client.latest("r1"), client.latest("r2")
        assert s1.valid and s1.pose == pytest.approx((0.5, 0.25, A), abs=1e-6)
        assert not s2.valid  # tracking lost is reported, not hidden
        # sample time = receive time − server latency (0.05 s from the stamps)
        assert t_send - 0.05 - 0.01 <= s1.time <= time.monotonic() - 0.05 + 1e-6
        assert client.seen_ids >= {1, 2}
        server.sendto(b"\x07\x00\xff\x00garbage", addr)  # header says 255 bytes: truncated
        time.sleep(0.1)
        assert client.parse_errors == 1
    finally:
        client.close()
        server.close()


@pytest.mark.parametrize(("clock_frequency", "extra", "age"), [
    (10_000_000, 0.0, 0.05),  # (1_500_000 - 1_000_000) ticks / 10 MHz: transmit - mid-exposure = 50 ms
    (10_000_000, 0.02, 0.07),  # plus the configured extra latency
    (5_000_000, 0.0, 0.1),  # the same stamps at half the clock rate: twice the age
    (0, 0.02, 0.02),  # a server that gives no clock rate: only the extra latency is known
])
def test_a_sample_is_dated_its_latency_before_its_receipt(clock_frequency: int, extra: float, age: float) -> None:
    """``MocapFrame.latency`` = (transmit - mid-exposure) / clock rate, as mje-nz/python_natnet computes it
    (``src/natnet/comms.py``, ``TimestampAndLatency._calculate``: ``system_latency_ticks =
    transmit_timestamp - camera_mid_exposure_timestamp``, "time from camera mid-exposure to Motive
    transmitting frame"): the pose was sampled that long *before* the datagram arrived, so its time is
    receive time - latency, never later than the receipt. No sockets: datagrams go straight to
    ``handle_datagram`` with a fixed receive time."""
    cfg = MocapConfig(rigid_bodies={"r1": 1, "r2": 2}, extra_latency=extra)
    client = NatNetClient(cfg, clock=lambda: 1000.0)
    client.handle_datagram(build_server_info(natnet_version=(3, 0, 0, 0), clock_frequency=clock_frequency),
                           receive_time=99.0)
    client.handle_datagram(_frame((3, 0)), receive_time=100.0)
    s1 = client.latest("r1")
    assert s1 is not None and s1.frame_number == 42
    assert s1.time == pytest.approx(100.0 - age, abs=1e-12)
    assert s1.time <= 100.0


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="natnet_version"):
        MocapConfig(natnet_version="four")
    with pytest.raises(ValueError, match="not supported"):
        MocapConfig(natnet_version="2.9")
    with pytest.raises(ValueError, match="unique"):
        MocapConfig(rigid_bodies={"a": 1, "b": 1})
    with pytest.raises(ValueError, match="up_axis"):
        MocapTransform(up_axis="x")  # type: ignore[arg-type]


def test_only_the_natnet_backend_exists() -> None:
    """The untested Qualisys client was removed (issue 26, item 6): asking for it is a clear config error."""
    import hiercon_mj.drivers.natnet as natnet

    with pytest.raises(ValueError, match=r"`backend` must be 'natnet'.*'qualisys'"):
        MocapConfig(backend="qualisys")  # type: ignore[arg-type]
    assert not hasattr(natnet, "QualisysClient")
    assert isinstance(natnet.make_pose_source(MocapConfig()), NatNetClient)


def test_client_over_loopback_multicast() -> None:
    """Multicast reception: the client joins the group on the loopback interface and parses the frames
    a sender publishes to that group (NatNet 4.1 given explicitly, as a multicast-only setup would)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    group = "239.255.42.99"
    cfg = MocapConfig(
        server_address="127.0.0.1", local_address="127.0.0.1", multicast=True, multicast_group=group,
        data_port=port, command_port=9, natnet_version="4.1", rigid_bodies={"r1": 1, "r2": 2},
    )  # fmt: skip
    client = NatNetClient(cfg)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        try:
            client.start(thread=False)
        except DriverError as exc:  # pragma: no cover - a host without multicast on loopback
            pytest.skip(f"no multicast on the loopback interface here: {exc}")
        sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        sender.sendto(_frame((4, 1)), (group, port))
        assert client.poll(2.0) == 1
        s1, s2 = client.latest("r1"), client.latest("r2")
        assert s1.valid and s1.pose == pytest.approx((0.5, 0.25, A), abs=1e-6) and s1.frame_number == 42
        assert not s2.valid
        # a frame sent to another group on the same port is not delivered to this client
        sender.sendto(_frame((4, 1)), ("239.255.42.98", port))
        assert client.poll(0.2) == 0
    finally:
        sender.close()
        client.close()


def _client_frame(number: int, quaternion: tuple[float, float, float, float], params: int = 0x01) -> bytes:
    """A 3.0 frame (NatNetClient.py grammar, as ``_frame``) with one rigid body 1 at (0.5, 0.015, -0.25)."""
    rb = struct.pack("<i3f4ffh", 1, 0.5, 0.015, -0.25, *quaternion, 0.0, params)
    out = struct.pack("<i", number) + struct.pack("<ii", 0, 0) + struct.pack("<i", 1) + rb
    out += struct.pack("<iiii", 0, 0, 0, 0) + struct.pack("<IId", 0, 0, 1.0) + struct.pack("<QQQ", 0, 0, 0)
    out += struct.pack("<hi", 0, 0)
    return struct.pack("<HH", 7, len(out)) + out


@pytest.mark.parametrize(
    "quaternion", [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0), (0.0, float("nan"), 0.0, 1.0)], ids=str
)
def test_a_tracked_body_without_a_rotation_is_not_a_valid_pose(quaternion: tuple[float, ...]) -> None:
    """Issue 26 item 4: a quaternion (0, 0, 0, 0) with the tracking-valid bit set has no heading (the
    transform would give 0 rad): the sample is reported not valid, counted, and said why."""
    client = NatNetClient(MocapConfig(natnet_version="3.0", rigid_bodies={"r1": 1}))
    client.handle_datagram(_client_frame(1, quaternion))  # type: ignore[arg-type]
    sample = client.latest("r1")
    assert sample is not None and not sample.valid
    assert client.bad_poses == 1 and "rigid body 1" in client.last_error and "valid" in client.last_error
    client.handle_datagram(_client_frame(2, (0.0, math.sin(A / 2), 0.0, math.cos(A / 2))))
    assert client.latest("r1").valid and client.latest("r1").pose == pytest.approx((0.5, 0.25, A), abs=1e-6)


def test_a_repeated_frame_is_not_new_data() -> None:
    """Issue 26 item 3: the same frame number again (a frozen server resending its last frame) does not
    refresh the sample, so the watchdog's mocap timeout sees the stream as lost."""
    client = NatNetClient(MocapConfig(natnet_version="3.0", rigid_bodies={"r1": 1}))
    q = (0.0, 0.0, 0.0, 1.0)
    client.handle_datagram(_client_frame(5, q), receive_time=1.0)
    client.handle_datagram(_client_frame(5, q), receive_time=2.0)
    assert client.latest("r1").time == 1.0 and client.repeated_frames == 1 and client.frames == 1
    assert "frame 5 received again" in client.last_error
    client.handle_datagram(_client_frame(6, q), receive_time=3.0)
    assert client.latest("r1").time == 3.0 and client.frames == 2
    client.handle_datagram(_client_frame(1, q), receive_time=4.0)  # a restarted server counts from 1 again
    assert client.latest("r1").time == 4.0
