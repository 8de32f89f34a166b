"""pymavlink, imported once, speaking MAVLink 2.

pymavlink speaks MAVLink 1 unless ``MAVLINK20`` is set *before* ``mavutil`` is
first imported (DESIGN.md, pitfalls). Every module that needs MAVLink imports it
from here, so the order cannot go wrong; if something imported ``mavutil``
earlier with MAVLink 1, we fail loudly rather than emit MAVLink 1 frames.
"""

from __future__ import annotations

import math
import os
import struct

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

try:
    from fastcrc.crc16 import mcrf4xx  # what pymavlink computes its CRC with, if present
except ImportError:  # pragma: no cover - pymavlink requires fastcrc; without it, slower
    mcrf4xx = None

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
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

# ArduCopter's custom_mode is the mode number.
ARDUPILOT_STABILIZE = 0
ARDUPILOT_ALT_HOLD = 2
ARDUPILOT_GUIDED = 4
ARDUPILOT_LOITER = 5
ARDUPILOT_RTL = 6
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


# The modes we name, keyed by custom_mode (PX4: only AUTO's sub mode counts).
MODE_NAMES_PX4 = {
    px4_custom_mode(PX4_MAIN_MANUAL): "MANUAL",
    px4_custom_mode(PX4_MAIN_ALTCTL): "ALTCTL",
    px4_custom_mode(PX4_MAIN_POSCTL): "POSCTL",
    px4_custom_mode(PX4_MAIN_OFFBOARD): "OFFBOARD",
    px4_custom_mode(PX4_MAIN_STABILIZED): "STABILIZED",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF): "AUTO.TAKEOFF",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER): "AUTO.LOITER",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION): "AUTO.MISSION",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL): "AUTO.RTL",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND): "AUTO.LAND",
}
MODE_NAMES_ARDUPILOT = {
    ARDUPILOT_STABILIZE: "STABILIZE",
    ARDUPILOT_ALT_HOLD: "ALT_HOLD",
    ARDUPILOT_GUIDED: "GUIDED",
    ARDUPILOT_LOITER: "LOITER",
    ARDUPILOT_RTL: "RTL",
    ARDUPILOT_LAND: "LAND",
    ARDUPILOT_GUIDED_NOGPS: "GUIDED_NOGPS",
}


def mode_name(flavour: str | None, custom_mode: int | None) -> str | None:
    """The name of HEARTBEAT's ``custom_mode`` for ``flavour`` ("px4", else ArduPilot);
    a mode we do not name reads as its number (``AUTO.7``, ``main 9``, ``mode 3``)."""
    if custom_mode is None:
        return None
    if flavour != "px4":
        return MODE_NAMES_ARDUPILOT.get(custom_mode, f"mode {custom_mode}")
    main, sub = px4_mode_parts(custom_mode)
    # PX4 uses the sub mode only under AUTO; the low 16 bits are not the mode's
    key = px4_custom_mode(main, sub if main == PX4_MAIN_AUTO else 0)
    fallback = f"AUTO.{sub}" if main == PX4_MAIN_AUTO else f"main {main}"
    return MODE_NAMES_PX4.get(key, fallback)


def euler_from_mavlink_quaternion(
    w: float, x: float, y: float, z: float
) -> tuple[float, float, float]:
    """MAVLink's attitude quaternion q = [w, x, y, z] (Hamilton, rotating local NED into
    body FRD, as SET_ATTITUDE_TARGET carries it) → ZYX Euler (roll, pitch, yaw) in rad.

    The entries of q's rotation matrix R (body FRD → NED coordinates;
    R₃₂ = 2(wx + yz), R₃₃ = w² − x² − y² + z², …) are quadratic in q, so dividing by
    |q|² instead of normalising first takes any non-zero q: roll = atan2(R₃₂, R₃₃),
    pitch = −asin(R₃₁), yaw = atan2(R₂₁, R₁₁). Scalar ``math``: one setpoint at a time.
    """
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    sin_pitch = 2.0 * (w * y - x * z) / (ww + xx + yy + zz)
    return (
        math.atan2(2.0 * (w * x + y * z), ww - xx - yy + zz),
        math.asin(max(-1.0, min(1.0, sin_pitch))),
        math.atan2(2.0 * (w * z + x * y), ww + xx - yy - zz),
    )


def limit_tilt(roll_rad: float, pitch_rad: float, tilt_max_rad: float) -> tuple[float, float]:
    """Roll and pitch (rad, ZYX) with the thrust axis inside the cone of half-angle
    ``tilt_max_rad`` about the vertical, pointing the same way (azimuth kept).

    An autopilot's tilt limit (PX4's MPC_TILTMAX_AIR, ArduPilot's ANGLE_MAX). The tilt
    is acos(cφ·cθ); in the heading frame the thrust axis (−z body) points forward
    −cφ·sθ, right sφ, up cφ·cθ. Scalar ``math``: one vehicle, every period.
    """
    if math.cos(roll_rad) * math.cos(pitch_rad) >= math.cos(tilt_max_rad):
        return roll_rad, pitch_rad
    azimuth = math.atan2(math.sin(roll_rad), -math.cos(roll_rad) * math.sin(pitch_rad))
    forward = math.sin(tilt_max_rad) * math.cos(azimuth)
    right = math.sin(tilt_max_rad) * math.sin(azimuth)
    up = math.cos(tilt_max_rad)
    return math.atan2(right, math.hypot(forward, up)), math.atan2(-forward, up)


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


_decoders: dict[int, tuple | None] = {}


def _decoder(message_id: int) -> tuple | None:
    """(class, CRC_EXTRA byte, payload size, fields) of a message id, pymavlink's own
    layout: each field's (start, length) in the unpacked payload, in the order the
    class's constructor takes them (a length of 1 or a string: one value)."""
    if message_id not in _decoders:
        kind = mavlink.mavlink_map.get(message_id)
        if kind is None:
            _decoders[message_id] = None
        else:
            lengths, starts = kind.lengths, []
            for order in kind.orders:
                starts.append((sum(lengths[:order]), lengths[order]))
            _decoders[message_id] = (
                kind,
                bytes((kind.crc_extra,)),
                kind.unpacker.size,
                tuple(starts),
            )
    return _decoders[message_id]


def frame_values(data: bytes, start: int = 0) -> tuple | None:
    """(end, decoder, payload values) of the frame at ``data[start:]`` when it is a
    whole, unsigned MAVLink 2 frame of a known kind with a good CRC (``_decoder``'s
    tuple; the values unpacked in the wire's order, the trailing zeros MAVLink 2 drops
    put back), else None. The one reader of a frame's header and CRC: ``decode_frames``
    builds messages on it, the emulator's ``wire.setpoint_fields`` takes the values."""
    size = len(data)
    if size - start < 12 or data[start] != 0xFD or data[start + 2] != 0 or mcrf4xx is None:
        return None
    length = data[start + 1]
    end = start + 12 + length
    if end > size:
        return None
    decoder = _decoder(data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16)
    if decoder is None:
        return None
    kind, crc_extra, payload_size, _ = decoder
    if mcrf4xx(data[start + 1 : end - 2] + crc_extra, 0xFFFF) != data[end - 2] | data[end - 1] << 8:
        return None
    payload = data[start + 10 : end - 2]
    if length < payload_size:
        payload += bytes(payload_size - length)
    return end, decoder, kind.unpacker.unpack(payload[:payload_size])


def decode_frames(data: bytes) -> list | None:
    """The messages of a datagram of whole, unsigned MAVLink 2 frames of known kinds with
    good CRCs (``frame_values``), decoded to what pymavlink's parser gives (fields,
    header, buffer, CRC); None for anything else — a signed, truncated, corrupted or
    unknown frame, MAVLink 1, a stray byte — which the caller hands to pymavlink, so that
    what is odd is judged exactly as before. pymavlink's byte-by-byte parser costs
    ≈ 25 µs a frame; this, one ``struct`` call and fastcrc's CRC-16/MCRF4XX (X.25, the
    one pymavlink uses). tests/test_mavlink.py checks it against pymavlink on every
    message kind."""
    if mcrf4xx is None:
        return None
    messages = []
    start, size = 0, len(data)
    while start < size:
        found = frame_values(data, start)
        if found is None:
            return None
        end, (kind, _, _, fields), values = found
        arguments = []
        for first, count in fields:
            value = values[first]
            if isinstance(value, bytes):
                value = value.rstrip(b"\0")
            elif count > 1:
                value = list(values[first : first + count])
            arguments.append(value)
        try:
            message = kind(*arguments)
        except Exception:  # a constructor that chokes on hostile contents: pymavlink's call
            return None
        frame = data[start:end]
        message._signed = False
        message._msgbuf = bytearray(frame)
        message._payload = frame[6:-2]
        message._crc = data[end - 2] | data[end - 1] << 8
        message._header = mavlink.MAVLink_header(
            kind.id,
            0,
            data[start + 3],
            end - start - 12,
            data[start + 4],
            data[start + 5],
            data[start + 6],
        )
        messages.append(message)
        start = end
    return messages


def parse_datagram(mav, data: bytes, datagrams: bool) -> list | None:
    """The messages in ``data`` (BAD_DATA ones included, for the caller to count), or None
    when a hostile chunk made the parser raise. Over UDP (``datagrams``) each datagram
    holds whole frames: the parser starts afresh, so a truncated frame cannot swallow
    the start of the next one. The service's link and the emulator read through it."""
    if datagrams:
        reset_parser(mav)
    try:
        return mav.parse_buffer(data) or []
    except Exception:  # pymavlink raises what its decoders raise
        return None


def pack(mav, message) -> bytes:
    """Encode ``message`` with ``mav``'s ids and sequence number, and advance the sequence."""
    data = bytes(message.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_SETPOINT = mavlink.MAVLink_set_attitude_target_message
_SETPOINT_CRC_EXTRA = bytes((_SETPOINT.crc_extra,))


def frame_v2(mav, message_id: int, crc_extra: bytes, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame of ``payload`` (a message's packed fields) with
    ``mav``'s ids and sequence number, byte for byte what pymavlink writes: the trailing
    zeros stripped (one byte stays), the CRC over header, payload and CRC_EXTRA. The
    sequence advances. Needs fastcrc (``mcrf4xx``); pymavlink's framing costs ≈ 8 µs."""
    payload = payload.rstrip(b"\0") or payload[:1]
    header = _HEADER.pack(
        0xFD,
        len(payload),
        0,
        0,
        mav.seq,
        mav.srcSystem,
        mav.srcComponent,
        message_id & 0xFFFF,
        message_id >> 16,
    )
    mav.seq = (mav.seq + 1) % 256
    return header + payload + _CRC.pack(mcrf4xx(header[1:] + payload + crc_extra, 0xFFFF))


def attitude_target_frame(
    mav, boot_ms: int, target_system: int, target_component: int, type_mask: int, q, thrust
) -> bytes:
    """SET_ATTITUDE_TARGET framed for ``mav`` (no body rates), as ``pack`` would frame
    ``MAVLink_set_attitude_target_message``, without building the message: the daemon
    sends one per vehicle per tick. Unsigned only; without fastcrc, or signing, the
    message goes through pymavlink."""
    if mcrf4xx is None or mav.signing.sign_outgoing:
        return pack(
            mav,
            _SETPOINT(
                boot_ms, target_system, target_component, type_mask, q, 0.0, 0.0, 0.0, thrust
            ),
        )
    payload = _SETPOINT.unpacker.pack(
        boot_ms, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, thrust,
        target_system, target_component, type_mask,
    )  # fmt: skip
    return frame_v2(mav, _SETPOINT.id, _SETPOINT_CRC_EXTRA, payload)
