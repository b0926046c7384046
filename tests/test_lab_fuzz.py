"""Random, truncated and mutated bytes into every lab decoder: a clear error or a valid result, never a crash.

The decoders may only raise ``ValueError`` (NatNet, radio replies) and the client threads' entry points
(``NatNetClient.handle_datagram``, ``RadioLink.exchange``) must absorb everything (counted as parse errors /
raised as ``DriverError``, which the transfer thread records).
"""

from __future__ import annotations

import contextlib
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hiercon_mj.drivers.emulators.natnet_wire import FrameContent, WireRigidBody, encode_frame, encode_model_definitions
from hiercon_mj.drivers.natnet import (
    MocapConfig,
    NatNetClient,
    parse_frame,
    parse_message,
    parse_model_definitions,
    parse_server_info,
)
from hiercon_mj.drivers.radio import RadioLink, decode_packet, decode_reply
from hiercon_mj.errors import DriverError

VERSIONS = st.sampled_from([(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)])
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_FULL = FrameContent(
    marker_sets=[("m", [(0.1, 0.2, 0.3)])], legacy_markers=[(1.0, 2.0, 3.0)],
    skeletons=[(1, [WireRigidBody(9)])], assets=[(2, [WireRigidBody(8)], [(3, (0.0, 0.0, 0.0), 0.01, 0, 0.0)])],
    labeled_markers=[(4, (0.0, 0.0, 0.0), 0.01, 0, 0.0)], force_plates=[(5, [[1.0, 2.0]])], devices=[(6, [[3.0]])],
)  # fmt: skip


def _valid_frame(version: tuple[int, int]) -> bytes:
    return encode_frame(version, 3, [WireRigidBody(1), WireRigidBody(2)], content=_FULL, timestamp=1.0)[4:]


def _valid_modeldef(version: tuple[int, int]) -> bytes:
    return encode_model_definitions(
        version, [(1, "a"), (2, "b")], marker_sets=[("m", ["x"])], skeletons=[(3, "s", [(4, "bone")])],
        devices=[(5, "d", ["c"])], cameras=["cam"],
    )[4:]  # fmt: skip


def _only_value_error(fn: object, *args: object) -> None:
    with contextlib.suppress(ValueError):
        fn(*args)  # type: ignore[operator]


@FUZZ
@given(st.binary(max_size=600), VERSIONS)
@pytest.mark.slow
def test_random_bytes_into_natnet_decoders(data: bytes, version: tuple[int, int]) -> None:
    _only_value_error(parse_frame, data, version)
    _only_value_error(parse_model_definitions, data, version)
    _only_value_error(parse_server_info, data)
    _only_value_error(parse_message, data, version)


@FUZZ
@given(VERSIONS, st.data())
@pytest.mark.slow
def test_truncated_and_mutated_natnet_messages(version: tuple[int, int], data: st.DataObject) -> None:
    for valid, parse in ((_valid_frame(version), parse_frame), (_valid_modeldef(version), parse_model_definitions)):
        cut = data.draw(st.integers(0, len(valid)))
        _only_value_error(parse, valid[:cut], version)
        buf = bytearray(valid)
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(buf) - 1))
            buf[i] = data.draw(st.integers(0, 255))
        _only_value_error(parse, bytes(buf), version)
        # a count field set to an arbitrary int32
        i = data.draw(st.integers(0, max(0, len(buf) - 4)))
        struct.pack_into("<i", buf, i, data.draw(st.integers(-(2**31), 2**31 - 1)))
        _only_value_error(parse, bytes(buf), version)


@FUZZ
@given(st.lists(st.binary(max_size=300), max_size=8), VERSIONS)
@pytest.mark.slow
def test_client_thread_entry_never_raises(datagrams: list[bytes], version: tuple[int, int]) -> None:
    client = NatNetClient(MocapConfig(natnet_version=f"{version[0]}.{version[1]}", rigid_bodies={"r": 1}))
    for d in datagrams:
        for msg in (d, struct.pack("<HH", 7, len(d)) + d, struct.pack("<HH", 5, len(d)) + d):
            client.handle_datagram(msg)
    assert client.parse_errors <= 3 * len(datagrams)


@FUZZ
@given(st.binary(min_size=0, max_size=80))
def test_random_bytes_into_radio_decoders(data: bytes) -> None:
    _only_value_error(decode_reply, data)
    _only_value_error(decode_packet, data)
    if len(data) == 64:
        assert len(decode_reply(data)) == 4  # any 64 bytes are a valid reply


class _RandomTransport:
    def __init__(self, replies: list[bytes]) -> None:
        self.replies = replies

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        return len(data)

    def read(self, endpoint: int, size: int, timeout: int | None = None) -> bytes:
        return self.replies.pop(0) if self.replies else b""


@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=80), st.binary(min_size=64, max_size=64)), min_size=1, max_size=10))
@pytest.mark.slow
def test_radio_exchange_turns_garbage_into_driver_errors(replies: list[bytes]) -> None:
    link = RadioLink(_RandomTransport(list(replies)), [3001, 3002])
    for _ in replies:
        with contextlib.suppress(DriverError):
            link.exchange()
    s = link.stats(3001)
    assert 0 <= s.acked <= s.sent
