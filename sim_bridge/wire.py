"""MAVLink 2 framing on the emulator's hot path: byte for byte what pymavlink writes and reads.

A fleet of 100 emulated vehicles sends ~300 telemetry frames and reads ~100
setpoints every 20 ms; pymavlink's generic ``_pack`` (≈ 8 µs a frame) and its
byte-by-byte parser (≈ 30 µs a setpoint) were most of the emulator's time. Here:

- ``pack``: a message without arrays (LOCAL_POSITION_NED, ATTITUDE, HEARTBEAT,
  SYS_STATUS, COMMAND_ACK …) is framed with one ``struct`` call and fastcrc's
  CRC-16/MCRF4XX (X.25, the one pymavlink uses): the v2 header, the payload with
  its trailing zeros stripped (as pymavlink strips them), the CRC over header,
  payload and CRC_EXTRA. Anything else — arrays, strings, signing, no fastcrc —
  goes through pymavlink (``madrc_offboard.mavlink.pack``). Either way the
  sequence number advances.
- ``lone_setpoint``: a datagram that is exactly one unsigned MAVLink 2
  SET_ATTITUDE_TARGET frame with a good CRC decodes (``madrc_offboard.mavlink.
  decode_frames``, the daemon's fast path too) to the message pymavlink would give.
  Anything else returns None: the caller hands the datagram to pymavlink, so hostile
  or unusual input is judged exactly as before.

tests/test_emulator_fleet.py checks both against pymavlink on random messages.
"""

from __future__ import annotations

import operator

from madrc_offboard.mavlink import decode_frames, frame_v2, mavlink, mcrf4xx
from madrc_offboard.mavlink import pack as pymavlink_pack

SETPOINT = mavlink.MAVLink_set_attitude_target_message

_plans: dict[type, tuple | None] = {}


def _plan(kind: type) -> tuple | None:
    """(id, CRC_EXTRA byte, payload struct, field getter) of a message class without
    arrays, or None."""
    if kind not in _plans:
        plain = not any(kind.array_lengths) and len(kind.ordered_fieldnames) > 1
        _plans[kind] = (
            (
                kind.id,
                bytes((kind.crc_extra,)),
                kind.unpacker,
                operator.attrgetter(*kind.ordered_fieldnames),
            )
            if plain
            else None
        )
    return _plans[kind]


def pack(mav, message) -> bytes:
    """``message`` framed with ``mav``'s ids and sequence number; the sequence advances."""
    plan = _plan(type(message))
    if plan is None or mcrf4xx is None or mav.signing.sign_outgoing:
        return pymavlink_pack(mav, message)
    message_id, crc_extra, payload_struct, fields = plan
    return frame_v2(mav, message_id, crc_extra, payload_struct.pack(*fields(message)))


def lone_setpoint(data: bytes) -> SETPOINT | None:
    """The SET_ATTITUDE_TARGET that ``data`` is, alone and intact, or None."""
    messages = decode_frames(data)
    if messages is None or len(messages) != 1 or type(messages[0]) is not SETPOINT:
        return None
    return messages[0]
