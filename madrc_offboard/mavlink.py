"""pymavlink, imported once, speaking MAVLink 2.

pymavlink speaks MAVLink 1 unless ``MAVLINK20`` is set *before* ``mavutil`` is
first imported (DESIGN.md, pitfalls). Every module that needs MAVLink imports it
from here, so the order cannot go wrong; if something imported ``mavutil``
earlier with MAVLink 1, we fail loudly rather than emit MAVLink 1 frames.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

mavlink = mavutil.mavlink
if mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - depends on import order
    raise ImportError(
        "pymavlink was imported with MAVLink 1 before madrc_offboard.mavlink; "
        "set MAVLINK20=1 in the environment"
    )

# PX4's custom_mode: main mode in bits 16–23, sub mode in bits 24–31.
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_LAND = 6

# ArduCopter's custom_mode is the mode number.
ARDUPILOT_STABILIZE = 0
ARDUPILOT_ALT_HOLD = 2
ARDUPILOT_GUIDED = 4
ARDUPILOT_LOITER = 5
ARDUPILOT_LAND = 9
ARDUPILOT_GUIDED_NOGPS = 20

FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces it


def open_connection(url: str, source_system: int, source_component: int):
    """A pymavlink connection for ``url`` that parses robustly (a bad frame is skipped,
    not fatal), and whether it is UDP (one datagram = whole frames, from one address).

    Raises OSError with pymavlink's reason: it raises whatever its transport raises.
    """
    try:
        connection = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=source_component
        )
    except Exception as error:
        raise OSError(str(error)) from None
    connection.mav.robust_parsing = True
    return connection, isinstance(connection, mavutil.mavudp)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def frame_message_ids(data: bytes) -> list[int]:
    """Message ids of the MAVLink frames in a datagram, read from the headers alone.

    Cheap (no CRC, no decoding): for routing decisions such as "did a setpoint
    arrive?". Stops at the first byte that does not start a frame.
    """
    ids = []
    i = 0
    while i + 8 <= len(data):
        if data[i] == 0xFD and i + 10 <= len(data):
            ids.append(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            i += 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif data[i] == 0xFE:
            ids.append(data[i + 5])
            i += 8 + data[i + 1]
        else:
            break
    return ids


def reset_parser(mav) -> None:
    """Drop a partial frame: over UDP every datagram holds whole frames, so a truncated
    one must not swallow the start of the next datagram."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def pack(mav, message) -> bytes:
    """Encode ``message`` with ``mav``'s ids and sequence number, and advance the sequence."""
    data = bytes(message.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data
