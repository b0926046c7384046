"""An emulated Elisa-3 USB base station and robot firmware: pyusb's ``write``/``read``, simulated robots.

Built from the published layouts in :mod:`~hiercon_mj.drivers.emulators.layouts` (GCtronic's
``elisa3-lib.c``/``usb-comm.c`` for the USB side, ``elisa3_firmware_advanced`` ``mirf.c`` for the robot
side), not from the client code in :mod:`hiercon_mj.drivers.radio`:

* a ``write`` must be one 64-byte transfer with command byte ``0x27``; each 15-byte block addressed to a
  known robot is its radio payload ``rfData[0..12]``. A payload identical to the last one delivered to that
  robot is not delivered again (the reason for the rolling payload id).
* the firmware (``handleRFCommands``): sleep only on bytes 0..5 = 0, 0, 0, 0x08, 0, 0 (60 s asleep: no
  radio, motors off); otherwise bytes 4, 5 are the right/left set-points (sign-magnitude, 5 mm/s), kept
  until the next payload — the firmware has no command timeout; flags0 bit 4 runs ``resetOdometry()``.
* the reply: the ack payload is prepared *after* a payload is handled and travels with the ack of the
  *next* one (nRF24L01 ack payloads are preloaded), so the first ack after power-up carries none (status 1).
  Packets rotate 3, 4, 5, 6, 7 with the firmware's signed 16-bit values; packet 7's θ is
  ``(int16)(int)(θ · 573)`` of an unwrapped θ, x and y ``(int16)`` mm, wheel distances ``(int32)`` mm
  (C casts truncate toward zero; the 16-bit store wraps).

Fault injection: :attr:`EmulatedBaseStation.ack_loss` (payloads delivered, acks lost: status 0),
:attr:`EmulatedBaseStation.unreachable` (nothing delivered: status 2), :attr:`EmulatedBaseStation.loss_rate`
(each payload independently not delivered with this probability, status 2; seeded), per-robot battery ADC,
:attr:`EmulatedBaseStation.imu` (robots that report heading and gyro bytes, Elisa-3.5).
"""

from __future__ import annotations

import array
import dataclasses
import math
import random
import threading
from collections.abc import Mapping

from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.drivers.emulators.layouts import (
    ELISA3_BLOCK_STRIDE,
    ELISA3_COMMAND_BLOCK,
    ELISA3_REPLY_BLOCK_STRIDE,
    ELISA3_REPLY_PACKETS,
    ELISA3_SLEEP_PREFIX,
    ELISA3_USB_TRANSFER,
    pack_fields,
    unpack_fields,
)
from hiercon_mj.drivers.emulators.plant import RealTimePlant

__all__ = ["EmulatedBaseStation", "EmulatorUsbError", "firmware_speed"]

ENDPOINT_OUT = 0x01  # usb-comm.c: libusb_bulk_transfer(devh, 0x01, ...)
ENDPOINT_IN = 0x81  # usb-comm.c: libusb_bulk_transfer(devh, 0x81, ...)
COMMAND_CHANGE_STATE = 0x27
STATUS_NO_ACK, STATUS_EMPTY_ACK, STATUS_FAILED = 0, 1, 2
SPEED_UNIT = 0.005  # mirf.c: "speed received (0..127) is expressed in 1/5 of mm/s (0..635 mm/s)"
SLEEP_SECONDS = 60.0  # mirf.c: sleep(60)
FIRMWARE_WHEEL_DIST_MM = 39.5  # constants.h WHEEL_DIST


class EmulatorUsbError(IOError):
    """What the emulated device raises where pyusb raises ``usb.core.USBError`` (timeouts, bad calls)."""


def _usb_timeout_error(msg: str) -> Exception:
    try:
        import usb.core

        return usb.core.USBTimeoutError(msg, errno=110)
    except Exception:  # pyusb missing or its signature changed: a plain I/O error says the same
        return EmulatorUsbError(msg)


def firmware_speed(byte: int) -> float:
    """Set-point [m/s] the firmware takes from a speed byte: ``(b & 0x7F)``, forward when bit 7 is set."""
    magnitude = (byte & 0x7F) * SPEED_UNIT
    return magnitude if byte & 0x80 else -magnitude


def _c_int(v: float, bits: int) -> int:
    """A C cast of ``v`` to a ``bits``-bit two's-complement integer: truncation toward zero, then the low
    ``bits`` bits (avr-gcc converts through a 32-bit long)."""
    t = int(v)  # truncates toward zero like C
    t &= (1 << bits) - 1
    return t - (1 << bits) if t >> (bits - 1) else t


@dataclasses.dataclass
class _Firmware:
    """What one robot's firmware keeps between radio packets."""

    name: str
    last_payload: bytes | None = None
    packet_id: int = 3
    ack_payload: bytes | None = None  # preloaded for the next ack (None until the first packet)
    asleep_until: float = -math.inf
    right_byte: int = 0x80
    left_byte: int = 0x80


class EmulatedBaseStation:
    """The base station's USB device, answering for the simulated robots of ``plant``.

    Args:
        plant: the simulated team in real time.
        addresses: radio address → robot name in the plant.
        battery_adc: battery ADC reported per robot name (default 900 ≈ 78 %).
        imu: robot names whose firmware reports the heading (packet 6 byte 15) and gyro Z (packet 7 byte 15)
            from the simulation (Elisa-3.5); the others report 0 there.
        loss_seed: seed of the random packet loss (:attr:`loss_rate`).
    """

    idVendor = 0x1915
    idProduct = 0x0101

    def __init__(
        self,
        plant: RealTimePlant,
        addresses: Mapping[int, str],
        *,
        battery_adc: Mapping[str, int] | None = None,
        imu: set[str] | None = None,
        loss_seed: int = 0,
    ) -> None:
        unknown = sorted(set(addresses.values()) - set(plant.robot_names))
        if unknown:
            raise KeyError(f"addresses map to robots the plant does not have: {unknown}")
        self.plant = plant
        self.addresses = dict(addresses)
        self.battery_adc = {n: 900 for n in plant.robot_names} | dict(battery_adc or {})
        self.imu = set(imu or ())
        self.ack_loss: set[int] = set()
        self.unreachable: set[int] = set()
        self.loss_rate = 0.0
        self._rng = random.Random(loss_seed)
        self._fw = {a: _Firmware(n) for a, n in self.addresses.items()}
        self._reply: bytes | None = None
        self._lock = threading.Lock()
        self.writes = 0
        self.delivered: dict[int, int] = dict.fromkeys(self.addresses, 0)
        self.duplicates = 0
        self.sleeps: dict[int, int] = dict.fromkeys(self.addresses, 0)
        self.odometry_resets: dict[int, int] = dict.fromkeys(self.addresses, 0)
        self.write_times: list[float] = []
        self._min_interval = math.inf

    # ------------------------------------------------------------ pyusb calls
    def set_configuration(self, *args: object) -> None:
        """pyusb compatibility (no-op)."""

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        """Accept one 64-byte transfer on the bulk OUT endpoint; returns the bytes written."""
        if endpoint != ENDPOINT_OUT:
            raise EmulatorUsbError(f"write to endpoint 0x{endpoint:02x}: the base station's OUT endpoint is 0x01")
        data = bytes(data)
        if len(data) != ELISA3_USB_TRANSFER:
            raise EmulatorUsbError(f"base station expects {ELISA3_USB_TRANSFER}-byte transfers, got {len(data)}")
        if data[0] != COMMAND_CHANGE_STATE:
            raise EmulatorUsbError(f"unsupported command byte 0x{data[0]:02x} (0x27 = change robot state)")
        reply = bytearray(4 * ELISA3_REPLY_BLOCK_STRIDE)
        with self._lock:
            now = self.plant.clock()
            self.writes += 1
            if self.write_times:
                self._min_interval = min(self._min_interval, now - self.write_times[-1])
            self.write_times.append(now)  # the plant's clock: wall, or virtual in lock-step
            if len(self.write_times) > 4096:
                del self.write_times[:2048]
            for k in range(4):
                base = 1 + ELISA3_BLOCK_STRIDE * k
                f = unpack_fields(ELISA3_COMMAND_BLOCK, data, base=base)
                address = (f["address_high"] << 8) | f["address_low"]  # type: ignore[operator]
                out = ELISA3_REPLY_BLOCK_STRIDE * k
                if address == 0:
                    reply[out] = STATUS_NO_ACK  # unused slot
                    continue
                fw = self._fw.get(address)
                lost = self.loss_rate > 0 and self._rng.random() < self.loss_rate
                if fw is None or address in self.unreachable or now < fw.asleep_until or lost:
                    reply[out] = STATUS_FAILED
                    continue
                payload = data[base : base + ELISA3_BLOCK_STRIDE - 2]  # rfData[0..12]
                preloaded = fw.ack_payload
                if payload == fw.last_payload:
                    self.duplicates += 1  # the radio does not deliver an identical payload twice
                else:
                    fw.last_payload = payload
                    self.delivered[address] += 1
                    self._handle(address, fw, payload, now)
                if address in self.ack_loss:
                    reply[out] = STATUS_NO_ACK
                    continue
                if preloaded is None:
                    reply[out] = STATUS_EMPTY_ACK
                else:
                    reply[out : out + ELISA3_REPLY_BLOCK_STRIDE] = preloaded
            self._reply = bytes(reply)
        return len(data)

    def read(self, endpoint: int, size_or_buffer: int, timeout: int | None = None) -> array.array:
        """Return the 64-byte reply to the last transfer (pyusb returns ``array('B')``)."""
        if endpoint != ENDPOINT_IN:
            raise EmulatorUsbError(f"read from endpoint 0x{endpoint:02x}: the base station's IN endpoint is 0x81")
        with self._lock:
            reply, self._reply = self._reply, None
        if reply is None:
            raise _usb_timeout_error("Operation timed out (no packet was written before this read)")
        n = size_or_buffer if isinstance(size_or_buffer, int) else len(size_or_buffer)
        return array.array("B", reply[: min(n, len(reply))])

    # ------------------------------------------------------------- firmware
    def _handle(self, address: int, fw: _Firmware, rf: bytes, now: float) -> None:
        """``handleRFCommands()`` for one delivered payload ``rf`` (13 bytes), then preload the ack payload."""
        if rf[:6] == ELISA3_SLEEP_PREFIX:
            self.sleeps[address] += 1
            fw.asleep_until = now + SLEEP_SECONDS / self.plant.real_time_factor
            fw.right_byte = fw.left_byte = 0x80
            self.plant.command(fw.name, WheelSpeeds(0.0, 0.0))
            fw.ack_payload = None
            return
        fw.right_byte, fw.left_byte = rf[4], rf[5]
        self.plant.command(fw.name, WheelSpeeds(firmware_speed(fw.left_byte), firmware_speed(fw.right_byte)))
        if rf[3] & 0x10:  # calibrateSensors(); resetOdometry();
            self.odometry_resets[address] += 1
            self.plant.reset_odometry(fw.name)
        fw.ack_payload = self._sensor_packet(fw)

    def _sensor_packet(self, fw: _Firmware) -> bytes:
        pid = fw.packet_id
        fw.packet_id = 3 if pid == 7 else pid + 1
        values: dict[str, object] = {"status": pid}
        imu = fw.name in self.imu
        if pid == 6:
            values |= {"acc_z": 64, "battery": int(self.battery_adc[fw.name])}  # acc z: 1 g = 64
            if imu:
                pose = self.plant.true_pose(fw.name)
                heading = 0 if pose is None else int(math.degrees(float(pose[2])) % 360.0)
                values["heading_half_deg"] = heading >> 1
        elif pid == 7:
            odom, wheels = self.plant.firmware_odometry(fw.name)
            values |= {
                "left_mm": _c_int(wheels[0] * 1000.0, 32),
                "right_mm": _c_int(wheels[1] * 1000.0, 32),
                "theta": _c_int(float(odom[2]) * 573.0, 16),
                "x_mm": _c_int(float(odom[0]) * 1000.0, 16),
                "y_mm": _c_int(float(odom[1]) * 1000.0, 16),
            }
            if imu:
                obs = self.plant.observation().robots[fw.name]
                left, right = (float(v) for v in obs.wheel_speeds)
                rate_dps = math.degrees((right - left) / (FIRMWARE_WHEEL_DIST_MM / 1000.0))
                raw = max(-8192, min(0x1FFF, int(rate_dps / 0.015625)))  # LSM6DS3 counts, clamped as in mirf.c
                values["gyro_z"] = raw >> 6
        # packets 3, 4, 5 stay zero: the simulation models no IR sensors, accelerometer x, y = 0 on the floor
        return bytes(pack_fields(ELISA3_REPLY_PACKETS[pid], values, ELISA3_REPLY_BLOCK_STRIDE))

    # ------------------------------------------------------------------ stats
    def speed_bytes(self, address: int) -> tuple[int, int]:
        """(right, left) speed bytes robot ``address``'s firmware is running now."""
        with self._lock:
            fw = self._fw[address]
            return fw.right_byte, fw.left_byte

    def min_write_interval(self) -> float:
        """Shortest time between two consecutive writes so far [s], on the plant's clock (the device-side
        view of the ≥ 4 ms cadence; ``inf`` before the second write)."""
        with self._lock:
            return self._min_interval

    def close(self) -> None:
        """pyusb-like ``dispose_resources`` (nothing to free)."""
