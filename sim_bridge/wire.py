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
  ``Fields`` (a message's class and field values, no pymavlink object: the
  autopilot's 50-100 Hz ATTITUDE and LOCAL_POSITION_NED) is framed the same way.
- ``lone_setpoint``: a datagram that is exactly one unsigned MAVLink 2
  SET_ATTITUDE_TARGET frame with a good CRC decodes (``madrc_offboard.mavlink.
  decode_frames``, the daemon's fast path too) to the message pymavlink would give;
  ``setpoint_fields``, the same datagrams, to the fields the autopilot uses.
  Anything else returns None: the caller hands the datagram to pymavlink, so hostile
  or unusual input is judged exactly as before.

tests/test_emulator_fleet.py checks them against pymavlink on random messages, and
tests/test_emulator_fast_path.py a whole fleet's flight against the slow path
(``FAST = False``).
"""

from __future__ import annotations

import operator

from madrc_offboard.mavlink import decode_frames, frame_v2, frame_values, mavlink, mcrf4xx
from madrc_offboard.mavlink import pack as pymavlink_pack

SETPOINT = mavlink.MAVLink_set_attitude_target_message
# False: every message is built and framed by pymavlink, every datagram decoded by its
# parser, and the truth is written by ``csv`` — the slow path the fast one is tested against
FAST = True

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


class Fields:
    """A message of ``kind`` (a pymavlink class) as its field values in the order its
    constructor takes them: ``pack`` frames it without building the object (building
    an ATTITUDE costs ≈ 1.1 µs, framing the values ≈ 0.9 µs)."""

    __slots__ = ("kind", "values")

    def __init__(self, kind: type, values: tuple) -> None:
        self.kind = kind
        self.values = values

    def get_type(self) -> str:
        return self.kind.msgname

    def message(self):
        """The pymavlink message these fields make."""
        return self.kind(*self.values)


def pack(mav, message) -> bytes:
    """``message`` framed with ``mav``'s ids and sequence number; the sequence advances."""
    fields = type(message) is Fields
    plan = _plan(message.kind if fields else type(message))
    if plan is None or mcrf4xx is None or mav.signing.sign_outgoing or not FAST:
        return pymavlink_pack(mav, message.message() if fields else message)
    message_id, crc_extra, payload_struct, getter = plan
    if fields and message.kind.fieldnames == message.kind.ordered_fieldnames:
        return frame_v2(mav, message_id, crc_extra, payload_struct.pack(*message.values))
    if fields:  # the wire's order is not the constructor's
        message = message.message()
    return frame_v2(mav, message_id, crc_extra, payload_struct.pack(*getter(message)))


def lone_setpoint(data: bytes) -> SETPOINT | None:
    """The SET_ATTITUDE_TARGET that ``data`` is, alone and intact, or None."""
    messages = decode_frames(data)
    if messages is None or len(messages) != 1 or type(messages[0]) is not SETPOINT:
        return None
    return messages[0]


def setpoint_fields(data: bytes) -> tuple | None:
    """(target_system, type_mask, q, thrust) of the SET_ATTITUDE_TARGET that ``data`` is,
    alone and intact — the datagrams ``lone_setpoint`` decodes, read by the same
    ``frame_values`` — or None; without the message object and its header (≈ 5 µs a
    setpoint of ≈ 9 µs decoded and handled)."""
    found = frame_values(data) if FAST else None
    if found is None or found[0] != len(data) or found[1][0] is not SETPOINT:
        return None
    # time_boot_ms, q[4], body rates[3], thrust, target_system, target_component, type_mask
    values = found[2]
    return values[9], values[11], list(values[1:5]), values[8]
