"""Field tables of the published Elisa-3 and NatNet wire layouts, for the emulators and the tests.

Every entry names where the layout is published, so the emulators (and the byte-by-byte tests) are built
from the sources, not from the client code in :mod:`hiercon_mj.drivers.radio` / :mod:`~hiercon_mj.drivers.natnet`:

* ``elisa3-lib.c`` / ``usb-comm.c``: GCtronic ``elisa3_remote_library`` (PC side of the USB base station):
  ``transferData()`` fills ``TX_buffer`` and parses ``RX_buffer``; ``usb_send()`` always passes 64 bytes to
  ``libusb_bulk_transfer``.
* ``mirf.c`` / ``motors.c`` / ``utility.c`` / ``variables.c``: GCtronic ``elisa3_firmware_advanced``
  (robot side): ``handleRFCommands()`` reads ``rfData[0..12]`` and writes ``ackPayload[0..15]``.
* ``NatNetTypes.h`` (``sSender``, ``sSender_Server``, ``sConnectionOptions``, ``#pragma pack(1)``) and
  the ``NatNetClient.py`` sample (NatNet SDK 4.1): message framing, the connect request and the
  frame-of-data / model-definition grammar per version.

A :class:`Field` is ``(name, offset, fmt)`` with a little-endian :mod:`struct` code; :func:`pack_fields` and
:func:`unpack_fields` apply a table to a buffer. Offsets are absolute within the named buffer.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Mapping, Sequence

__all__ = [
    "ELISA3_BLOCK_STRIDE",
    "ELISA3_COMMAND_BLOCK",
    "ELISA3_REPLY_BLOCK_STRIDE",
    "ELISA3_REPLY_PACKETS",
    "ELISA3_SLEEP_PREFIX",
    "ELISA3_USB_TRANSFER",
    "NATNET_CONNECT_PAYLOAD",
    "NATNET_CONNECT_PAYLOAD_SIZE",
    "NATNET_HEADER",
    "NATNET_SERVER_INFO",
    "NATNET_SERVER_INFO_SIZE",
    "Field",
    "pack_fields",
    "unpack_fields",
]


@dataclasses.dataclass(frozen=True)
class Field:
    """One field: ``name``, byte ``offset`` in its buffer, little-endian struct code ``fmt``, citation."""

    name: str
    offset: int
    fmt: str
    source: str = ""

    @property
    def size(self) -> int:
        """Bytes the field occupies."""
        return struct.calcsize("<" + self.fmt)


def pack_fields(table: Sequence[Field], values: Mapping[str, object], size: int, *, base: int = 0) -> bytearray:
    """A zeroed buffer of ``size`` bytes with every field of ``table`` that ``values`` names written at
    ``base + offset``. Raises ``KeyError`` for a value no field has, ``struct.error`` for a value out of range."""
    unknown = set(values) - {f.name for f in table}
    if unknown:
        raise KeyError(f"no field {sorted(unknown)} in this layout (fields: {[f.name for f in table]})")
    buf = bytearray(size)
    for f in table:
        if f.name in values:
            struct.pack_into("<" + f.fmt, buf, base + f.offset, values[f.name])
    return buf


def unpack_fields(table: Sequence[Field], data: bytes | bytearray, *, base: int = 0) -> dict[str, object]:
    """Every field of ``table`` read from ``data`` at ``base + offset``."""
    return {f.name: struct.unpack_from("<" + f.fmt, data, base + f.offset)[0] for f in table}


# ============================================================================================ Elisa-3
_LIB = "elisa3-lib.c transferData()"
_FW = "mirf.c handleRFCommands()"

#: One USB bulk OUT transfer: ``usb-comm.c usb_send()`` calls ``libusb_bulk_transfer(devh, 0x01, data, 64, ...)``
#: whatever ``nbytes`` is (``PACKETS_SIZE 64``); byte 0 the command (``TX_buffer[0]=0x27``); bytes 61..63 unused
#: (``UNUSED_BYTES 3``). The bulk IN reply is 64 bytes too (``usb_receive(RX_buffer, 64)``).
ELISA3_USB_TRANSFER = 64
ELISA3_BLOCK_STRIDE = 15  # ROBOT_PACKET_SIZE = PAYLOAD_SIZE 13 + ADDR_SIZE 2
ELISA3_REPLY_BLOCK_STRIDE = 16  # "16 bytes for each one" (usb_receive comment), ackPayload[16]

#: Command block of robot ``k`` (0..3): offsets relative to ``1 + 15 k`` (``TX_buffer[k*ROBOT_PACKET_SIZE + 1 + i]``);
#: the firmware sees bytes +0..+12 as ``rfData[0..12]``.
ELISA3_COMMAND_BLOCK: tuple[Field, ...] = (
    Field("red", 0, "B", f"{_LIB}: TX_buffer[+1] = redLed; {_FW}: rfData[0] → pwm_red, 0..100"),
    Field("blue", 1, "B", f"{_LIB}: TX_buffer[+2] = blueLed; {_FW}: rfData[1] → pwm_blue"),
    Field("green", 2, "B", f"{_LIB}: TX_buffer[+3] = greenLed; {_FW}: rfData[2] → pwm_green"),
    Field("flags0", 3, "B", f"{_LIB}: TX_buffer[+4] = flagsTX[id][0]; {_FW}: rfData[3] bits 0,1,2,3,4,6,7"),
    Field("right", 4, "B", f"{_LIB}: TX_buffer[+5] = speed(rightSpeed); {_FW}: rfData[4] → pwm_right_desired"),
    Field("left", 5, "B", f"{_LIB}: TX_buffer[+6] = speed(leftSpeed); {_FW}: rfData[5] → pwm_left_desired"),
    Field("green_leds", 6, "B", f"{_LIB}: TX_buffer[+7] = smallLeds; {_FW}: rfData[6] bit i → GREEN_LEDi"),
    Field("flags1", 7, "B", f"{_LIB}: TX_buffer[+8] = flagsTX[id][1]; {_FW}: rfData[7] bit0 odometry calibration"),
    Field("payload_id", 8, "B", f"{_LIB}: TX_buffer[+9] = payloadId (identical payloads are not delivered)"),
    Field("address_high", 13, "B", f"{_LIB}: TX_buffer[+14] = (robotAddress>>8)&0xFF"),
    Field("address_low", 14, "B", f"{_LIB}: TX_buffer[+15] = robotAddress&0xFF"),
)

#: ``rfData[0..5]`` of a sleep command: the firmware sleeps (60 s) only on exactly these six bytes
#: (``mirf.c``: ``rfData[0]==0 && ... && rfData[3]==0b00001000 && rfData[4]==0 && rfData[5]==0``); the library's
#: sleep branch writes zeros for R, B, G, both speeds and the LEDs (``if(sleepEnabledFlag[k] == 1)``).
ELISA3_SLEEP_PREFIX = bytes([0, 0, 0, 0x08, 0, 0])

#: Sensor packets of the 16-byte reply block of robot ``k`` (offsets relative to ``16 k``). Byte 0 is the
#: status / packet id (``ackPayload[0] = packetId``; the base station puts 0 = sent without ack, 1 = ack
#: without payload, 2 = transfer failed, and the library counts every value ≤ 2 as an error:
#: ``if(RX_buffer[0] <= 2) numOfErrors++``). Values are the firmware's 16-bit ``int`` (signed) written low byte
#: first (``ackPayload[2i+1] = v&0xFF; ackPayload[2i+2] = v>>8``), read back sign-extended by the library
#: (``((signed int)RX_buffer[2]<<8)|(unsigned char)RX_buffer[1]``).
ELISA3_REPLY_PACKETS: Mapping[int, tuple[Field, ...]] = {
    3: (
        Field("status", 0, "B", f"{_FW}: ackPayload[0] = packetId = 3"),
        *(
            Field(f"prox{i}", 1 + 2 * k, "h", f"{_FW}: proximityResult[{i}] (int)")
            for k, i in enumerate((0, 1, 2, 3, 5, 6, 7))
        ),
        Field("flags", 15, "B", f"{_FW}: CHARGE_ON | BUTTON0<<1 | CHARGE_STAT<<2"),
    ),
    4: (
        Field("status", 0, "B", f"{_FW}: packetId = 4"),
        Field("prox4", 1, "h", f"{_FW}: proximityResult[4] (int)"),
        *(Field(f"ground{i}", 3 + 2 * i, "h", f"{_FW}: proximityResult[{8 + i}] (int)") for i in range(4)),
        Field("acc_x", 11, "h", f"{_FW}: accX (signed int)"),
        Field("acc_y", 13, "h", f"{_FW}: accY (signed int)"),
        Field("tv_remote", 15, "B", f"{_FW}: irCommand (unsigned char)"),
    ),
    5: (
        Field("status", 0, "B", f"{_FW}: packetId = 5"),
        *(
            Field(f"ambient{i}", 1 + 2 * k, "h", f"{_FW}: proximityValue[{2 * i}] (ambient), read signed by {_LIB}")
            for k, i in enumerate((0, 1, 2, 3, 5, 6, 7))
        ),
        Field("selector", 15, "B", f"{_FW}: currentSelector (unsigned char)"),
    ),
    6: (
        Field("status", 0, "B", f"{_FW}: packetId = 6"),
        Field("ambient4", 1, "h", f"{_FW}: proximityValue[8]"),
        *(Field(f"ambient_ground{i}", 3 + 2 * i, "h", f"{_FW}: proximityValue[{16 + 2 * i}]") for i in range(4)),
        Field("acc_z", 11, "h", f"{_FW}: accZ (signed int)"),
        Field("battery", 13, "h", f"{_FW}: batteryLevel (ADC)"),
        Field("heading_half_deg", 15, "B", f"{_FW}: heading>>1 (0..179, 2° steps; {_LIB}: heading = byte<<1)"),
    ),
    7: (
        Field("status", 0, "B", f"{_FW}: packetId = 7"),
        Field("left_mm", 1, "i", f"{_FW}: (signed long)leftMotSteps = (signed long)leftDist [mm] (motors.c)"),
        Field("right_mm", 5, "i", f"{_FW}: (signed long)rightMotSteps [mm]"),
        Field("theta", 9, "h", f"{_FW}: (signed int)(lastTheta*573.0); motors.c θ = (rightDist-leftDist)/WHEEL_DIST"),
        Field("x_mm", 11, "h", f"{_FW}: (unsigned int)xPos, read signed by {_LIB}"),
        Field("y_mm", 13, "h", f"{_FW}: (unsigned int)yPos"),
        Field("gyro_z", 15, "b", f"{_FW}: clamp(gyroZ, -8192, 0x1FFF)>>6 ({_LIB}: gyroZ = RX_buffer[15]<<6)"),
    ),
}

# ============================================================================================= NatNet
_NT = "NatNetTypes.h"
_PY = "NatNetClient.py (SDK 4.1)"

#: ``sPacket``: ``uint16_t iMessage; uint16_t nDataBytes;`` then the payload.
NATNET_HEADER: tuple[Field, ...] = (
    Field("message_id", 0, "H", f"{_NT} sPacket.iMessage"),
    Field("size", 2, "H", f"{_NT} sPacket.nDataBytes"),
)

#: Connect request payload (message 0): ``sSender`` (szName[256] "Ping", Version[4], NatNetVersion[4]) then
#: ``sConnectionOptions`` (bool subscribedDataOnly, uint8_t BitstreamVersion[4]), packed (``#pragma pack(1)``).
#: ``NatNetClient.py send_request(NAT_CONNECT)`` sends a 270-byte array ("Ping", [264] = 0, [265..268] = version)
#: plus a terminating NUL: 271 bytes.
NATNET_CONNECT_PAYLOAD: tuple[Field, ...] = (
    Field("name", 0, "256s", f"{_NT} sSender.szName; {_PY}: 'Ping'"),
    Field("app_version", 256, "4s", f"{_NT} sSender.Version"),
    Field("natnet_version", 260, "4s", f"{_NT} sSender.NatNetVersion"),
    Field("subscribed_data_only", 264, "B", f"{_NT} sConnectionOptions.subscribedDataOnly; {_PY}: [264] = 0"),
    Field("bitstream_version", 265, "4s", f"{_NT} sConnectionOptions.BitstreamVersion; {_PY}: [265..268]"),
)
NATNET_CONNECT_PAYLOAD_SIZE = 271

#: Server-info payload (message 1): ``sSender_Server`` = sSender, uint64 HighResClockFrequency, uint16 DataPort,
#: bool IsMulticast, uint8 MulticastGroupAddress[4] (packed: 279 bytes).
NATNET_SERVER_INFO: tuple[Field, ...] = (
    Field("name", 0, "256s", f"{_NT} sSender.szName"),
    Field("app_version", 256, "4s", f"{_NT} sSender.Version"),
    Field("natnet_version", 260, "4s", f"{_NT} sSender.NatNetVersion"),
    Field("clock_frequency", 264, "Q", f"{_NT} sSender_Server.HighResClockFrequency"),
    Field("data_port", 272, "H", f"{_NT} sSender_Server.DataPort"),
    Field("multicast", 274, "B", f"{_NT} sSender_Server.IsMulticast"),
    Field("multicast_group", 275, "4s", f"{_NT} sSender_Server.MulticastGroupAddress"),
)
NATNET_SERVER_INFO_SIZE = 279
