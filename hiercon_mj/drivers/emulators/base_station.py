"""An emulated Elisa-3 USB base station: pyusb's ``write``/``read``, real packets, simulated robots.

Every ``write`` of a 61-byte command packet is decoded with the same code the protocol tests check
(:func:`~hiercon_mj.drivers.radio.decode_packet`); each block whose payload differs from the last one
delivered to that address (the radio drops identical payloads, hence the rolling payload id) sets the
simulated robot's wheel set-points through :class:`~hiercon_mj.drivers.emulators.plant.RealTimePlant`,
the same path a real robot's firmware takes. The following ``read`` returns the 64-byte reply: per block
the robot's next sensor packet in the rotation 3, 4, 5, 6, 7 built from the simulated state (odometry
packet 7 from the simulated firmware odometry), ``2`` (failed) for an address no robot has, ``0`` for
an unused slot.

Fault injection: :attr:`EmulatedBaseStation.ack_loss` (addresses whose commands arrive but whose acks
are lost: status 0), :attr:`EmulatedBaseStation.unreachable` (neither: status 2), per-robot battery ADC.
"""

from __future__ import annotations

import array
import itertools
import math
import threading
from collections.abc import Mapping

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.emulators.plant import RealTimePlant
from hiercon_mj.drivers.radio import (
    ENDPOINT_IN,
    ENDPOINT_OUT,
    PACKET_SIZE,
    REPLY_SIZE,
    STATUS_FAILED,
    STATUS_NO_ACK,
    AmbientGroundPacket,
    AmbientPacket,
    GroundPacket,
    OdometryPacket,
    ProximityPacket,
    ReplyBlock,
    decode_packet,
    encode_reply,
)

__all__ = ["EmulatedBaseStation", "EmulatorUsbError"]


class EmulatorUsbError(IOError):
    """What the emulated device raises where pyusb raises ``usb.core.USBError`` (timeouts, bad calls)."""


def _usb_timeout_error(msg: str) -> Exception:
    try:
        import usb.core

        return usb.core.USBTimeoutError(msg, errno=110)
    except Exception:  # pyusb missing or its signature changed: a plain I/O error says the same
        return EmulatorUsbError(msg)


def _int16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _int32(v: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(v))))


class EmulatedBaseStation:
    """The base station's USB device, answering for the simulated robots of ``plant``.

    Args:
        plant: the simulated team in real time.
        addresses: radio address → robot name in the plant.
        battery_adc: battery ADC reported per robot name (default 900 ≈ 78 %).
    """

    idVendor = 0x1915
    idProduct = 0x0101

    def __init__(
        self, plant: RealTimePlant, addresses: Mapping[int, str], *, battery_adc: Mapping[str, int] | None = None
    ) -> None:
        unknown = sorted(set(addresses.values()) - set(plant.robot_names))
        if unknown:
            raise KeyError(f"addresses map to robots the plant does not have: {unknown}")
        self.plant = plant
        self.addresses = dict(addresses)
        self.battery_adc = {n: 900 for n in plant.robot_names} | dict(battery_adc or {})
        self.ack_loss: set[int] = set()
        self.unreachable: set[int] = set()
        self._next_id = dict.fromkeys(self.addresses, 3)
        self._last_payload: dict[int, bytes] = {}
        self._reply: bytes | None = None
        self._lock = threading.Lock()
        self.writes = 0
        self.delivered: dict[int, int] = dict.fromkeys(self.addresses, 0)
        self.duplicates = 0
        self.write_times: list[float] = []

    # ------------------------------------------------------------ pyusb calls
    def set_configuration(self, *args: object) -> None:
        """pyusb compatibility (no-op)."""

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        """Accept one command packet on the bulk OUT endpoint; returns the bytes written."""
        if endpoint != ENDPOINT_OUT:
            raise EmulatorUsbError(f"write to endpoint 0x{endpoint:02x}: the base station's OUT endpoint is 0x01")
        data = bytes(data)
        if len(data) != PACKET_SIZE:
            raise EmulatorUsbError(f"base station expects {PACKET_SIZE}-byte packets, got {len(data)}")
        blocks = decode_packet(data)
        replies: list[ReplyBlock | int] = []
        with self._lock:
            self.writes += 1
            self.write_times.append(self.plant.clock())  # the plant's clock: wall, or virtual in lock-step
            if len(self.write_times) > 4096:
                del self.write_times[:2048]
            for block in blocks:
                if block is None:
                    replies.append(STATUS_NO_ACK)
                    continue
                name = self.addresses.get(block.address)
                if name is None or block.address in self.unreachable:
                    replies.append(STATUS_FAILED)
                    continue
                if self._last_payload.get(block.address) == block.raw:
                    self.duplicates += 1  # the radio does not deliver an identical payload twice
                else:
                    self._last_payload[block.address] = block.raw
                    self.delivered[block.address] += 1
                    self.plant.command(name, WheelSpeeds(block.left, block.right))
                if block.address in self.ack_loss:
                    replies.append(STATUS_NO_ACK)
                    continue
                replies.append(self._sensor_packet(block.address, name))
            self._reply = encode_reply(replies)
        return len(data)

    def read(self, endpoint: int, size_or_buffer: int, timeout: int | None = None) -> array.array:
        """Return the 64-byte reply to the last packet (pyusb returns ``array('B')``)."""
        if endpoint != ENDPOINT_IN:
            raise EmulatorUsbError(f"read from endpoint 0x{endpoint:02x}: the base station's IN endpoint is 0x81")
        with self._lock:
            reply, self._reply = self._reply, None
        if reply is None:
            raise _usb_timeout_error("Operation timed out (no packet was written before this read)")
        n = size_or_buffer if isinstance(size_or_buffer, int) else len(size_or_buffer)
        return array.array("B", reply[: min(n, REPLY_SIZE)])

    # -------------------------------------------------------------- sensors
    def _sensor_packet(self, address: int, name: str) -> ReplyBlock:
        pid = self._next_id[address]
        self._next_id[address] = 3 if pid == 7 else pid + 1
        if pid == 3:
            packet = ProximityPacket((0, 0, 0, 0, 0, 0, 0), 0)  # the simulation models no IR sensors
        elif pid == 4:
            packet = GroundPacket(0, (0, 0, 0, 0), 0, 0, 0)
        elif pid == 5:
            packet = AmbientPacket((0, 0, 0, 0, 0, 0, 0), 0)
        elif pid == 6:
            packet = AmbientGroundPacket(0, (0, 0, 0, 0), 64, int(self.battery_adc[name]))  # acc z: 1 g
        else:
            odom, wheels = self.plant.firmware_odometry(name)
            packet = OdometryPacket(
                _int32(wheels[0] * 1000.0), _int32(wheels[1] * 1000.0),
                _int16(math.degrees(odom[2]) * 10.0), _int16(odom[0] * 1000.0), _int16(odom[1] * 1000.0),
            )  # fmt: skip
        return ReplyBlock(pid, packet)

    # ------------------------------------------------------------------ stats
    def min_write_interval(self) -> float:
        """Shortest time between two consecutive writes so far [s], on the plant's clock (the device-side
        view of the ≥ 4 ms cadence; ``inf`` before the second write)."""
        with self._lock:
            t = self.write_times
            return min((b - a for a, b in itertools.pairwise(t)), default=math.inf)

    def close(self) -> None:
        """pyusb-like ``dispose_resources`` (nothing to free)."""
