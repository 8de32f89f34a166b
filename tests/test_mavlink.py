"""The wire-level helpers of madrc_offboard/mavlink.py: mode names, setpoint quaternions, tilt."""

import math

import numpy as np
import pytest
from pymavlink.quaternion import QuaternionBase

from madrc_offboard.mavlink import (
    MODE_NAMES_ARDUPILOT,
    MODE_NAMES_PX4,
    attitude_target_frame,
    decode_frames,
    euler_from_mavlink_quaternion,
    limit_tilt,
    mavlink,
    mode_name,
    pack,
    px4_custom_mode,
)


def test_euler_from_quaternion_matches_pymavlink(rng):
    # pitch inside ±90°, where ZYX Euler angles are unique
    for roll, pitch, yaw in rng.uniform(
        (-math.pi, -1.5, -math.pi), (math.pi, 1.5, math.pi), (200, 3)
    ):
        q = QuaternionBase([roll, pitch, yaw]).q
        ours = euler_from_mavlink_quaternion(*q)
        np.testing.assert_allclose(ours, QuaternionBase(list(q)).euler, atol=1e-12)
        np.testing.assert_allclose(ours, (roll, pitch, yaw), atol=1e-12)


def test_euler_from_quaternion_takes_any_scale(rng):
    """A setpoint's q need not be normalised: the angles of q and of k·q are the same."""
    for q in rng.normal(size=(50, 4)):
        unit = euler_from_mavlink_quaternion(*(q / np.linalg.norm(q)))
        np.testing.assert_allclose(euler_from_mavlink_quaternion(*(3.7 * q)), unit, atol=1e-12)
        np.testing.assert_allclose(euler_from_mavlink_quaternion(*(-q)), unit, atol=1e-12)


def test_mode_names_of_both_autopilots():
    """The one table the service's status and the emulator share: PX4's main and sub modes
    (the custom_mode's low bits are not the mode's), ArduCopter's numbers, and a name for
    whatever is not in them."""
    expected_px4 = {
        (1, 0): "MANUAL",
        (2, 0): "ALTCTL",
        (3, 0): "POSCTL",
        (4, 2): "AUTO.TAKEOFF",
        (4, 3): "AUTO.LOITER",
        (4, 4): "AUTO.MISSION",
        (4, 5): "AUTO.RTL",
        (4, 6): "AUTO.LAND",
        (6, 0): "OFFBOARD",
        (7, 0): "STABILIZED",
    }
    for (main, sub), name in expected_px4.items():
        assert mode_name("px4", px4_custom_mode(main, sub)) == name
        assert mode_name("px4", px4_custom_mode(main, sub) | 0x1234) == name
    expected_ardupilot = {0: "STABILIZE", 2: "ALT_HOLD", 4: "GUIDED", 5: "LOITER", 6: "RTL"}
    expected_ardupilot |= {9: "LAND", 20: "GUIDED_NOGPS"}
    for custom_mode, name in expected_ardupilot.items():
        assert mode_name("ardupilot", custom_mode) == name
        assert mode_name(None, custom_mode) == name  # not yet known: ArduPilot's numbers
    assert mode_name("px4", None) is None
    assert MODE_NAMES_PX4[px4_custom_mode(6)] == "OFFBOARD"
    assert MODE_NAMES_ARDUPILOT[20] == "GUIDED_NOGPS"
    assert mode_name("px4", px4_custom_mode(4, 9)) == "AUTO.9"
    assert mode_name("px4", px4_custom_mode(9)) == "main 9"
    assert mode_name("ardupilot", 99) == "mode 99"


@pytest.mark.parametrize("tilt_max_deg", [10.0, 30.0, 45.0])
def test_limit_tilt_cuts_at_the_cone_and_keeps_the_azimuth(rng, tilt_max_deg):
    tilt_max = math.radians(tilt_max_deg)
    for roll, pitch in rng.uniform(-1.2, 1.2, (100, 2)):
        limited = limit_tilt(roll, pitch, tilt_max)
        tilt = math.acos(math.cos(roll) * math.cos(pitch))
        if tilt <= tilt_max:
            assert limited == (roll, pitch)
            continue
        got = math.acos(math.cos(limited[0]) * math.cos(limited[1]))
        assert got == pytest.approx(tilt_max, abs=1e-12)
        # the thrust axis' horizontal direction (forward −cφ·sθ, right sφ) is kept
        wanted = (-math.cos(roll) * math.sin(pitch), math.sin(roll))
        turned = (-math.cos(limited[0]) * math.sin(limited[1]), math.sin(limited[0]))
        assert math.atan2(turned[1], turned[0]) == pytest.approx(
            math.atan2(wanted[1], wanted[0]), abs=1e-12
        )


INT_RANGES = {
    "int8_t": (-128, 127),
    "uint8_t": (0, 255),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}


def _random_value(kind: str, length: int, rng, text_as_bytes: bool):
    if kind == "char":
        count = int(rng.integers(0, length + 1)) if length else 1
        text = bytes(int(c) for c in rng.integers(33, 127, count))
        return text if text_as_bytes or not length else text.decode()
    if kind in ("float", "double"):
        values = [float(v) for v in rng.uniform(-1e4, 1e4, max(length, 1))]
    else:
        low, high = INT_RANGES[kind]
        values = [int(low + rng.random() * (high - low)) for _ in range(max(length, 1))]
    return values if length else values[0]


def _random_frame(kind, rng, sender) -> bytes:
    """A random ``kind`` framed by ``sender``; strings as bytes or as str, whichever the
    class's constructor takes."""
    ordered = kind.ordered_fieldnames
    for text_as_bytes in (True, False):
        arguments = [
            _random_value(
                kind.fieldtypes[i], kind.array_lengths[ordered.index(name)], rng, text_as_bytes
            )
            for i, name in enumerate(kind.fieldnames)
        ]
        try:
            data = bytes(kind(*arguments).pack(sender))
        except (TypeError, AttributeError):
            continue
        sender.seq = (sender.seq + 1) % 256
        return data
    raise AssertionError(f"cannot build a {kind.msgname}")


def _same(fast, slow) -> None:
    assert type(fast) is type(slow)
    assert fast.to_dict() == slow.to_dict()
    assert fast.get_header().__dict__ == slow.get_header().__dict__
    assert fast.get_msgbuf() == slow.get_msgbuf()
    assert (fast.get_crc(), fast.get_payload(), fast.get_signed()) == (
        slow.get_crc(),
        slow.get_payload(),
        slow.get_signed(),
    )


def test_the_fast_decoder_gives_what_pymavlink_gives_for_every_message_kind(rng):
    """``decode_frames`` (the daemon's and the emulator's fast path) against pymavlink's
    parser, on random messages of every kind of the dialect, alone and several to a
    datagram (a vehicle packs its streams so)."""
    sender = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    frames = []
    for kind in mavlink.mavlink_map.values():
        for _ in range(3):
            data = _random_frame(kind, rng, sender)
            fast = decode_frames(data)
            slow = mavlink.MAVLink(None).parse_buffer(data)
            assert fast is not None and len(fast) == len(slow) == 1, kind.msgname
            _same(fast[0], slow[0])
            frames.append(data)
    assert len(frames) == 3 * len(mavlink.mavlink_map) > 900
    for start in range(0, len(frames) - 4, 4):
        datagram = b"".join(frames[start : start + 4])
        fast = decode_frames(datagram)
        slow = mavlink.MAVLink(None).parse_buffer(datagram)
        assert fast is not None and len(fast) == len(slow) == 4
        for a, b in zip(fast, slow, strict=True):
            _same(a, b)


def test_the_fast_decoder_leaves_whatever_is_odd_to_pymavlink():
    position = mavlink.MAVLink_local_position_ned_message(1, 2.0, 3.0, -1.0, 0.1, 0.2, 0.3)
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(position.pack(sender))
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signer.signing.link_id = 1
    signer.signing.timestamp = 1
    signed = bytes(position.pack(signer))
    corrupted = bytearray(good)
    corrupted[12] ^= 0x01
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    unknown = bytearray(good)
    unknown[7:10] = (0xFF, 0xFF, 0x7F)
    assert decode_frames(good) is not None
    for odd in (
        signed,  # signing is checked by pymavlink's parser (or ours on it)
        bytes(corrupted),
        good[:-1],  # truncated
        good + b"\x00",  # a stray byte after a frame
        b"\x00" + good,
        bytes(unknown),
        b"",
        good + signed,
    ):
        assert decode_frames(odd) is None or odd == b"", odd
    assert decode_frames(b"") == []


def test_the_direct_setpoint_frame_is_pymavlinks_byte_for_byte(rng):
    """``attitude_target_frame`` (every vehicle, every tick) against pymavlink's packing
    of the same SET_ATTITUDE_TARGET, over random values, ids and a sequence wrap; a
    signing link goes through pymavlink, signed."""
    ours, theirs = mavlink.MAVLink(None, 255, 190), mavlink.MAVLink(None, 255, 190)
    ours.seq = theirs.seq = 250
    for _ in range(300):
        q = [float(v) for v in rng.normal(size=4)]
        boot_ms = int(rng.integers(0, 2**32))
        system, component = (int(v) for v in rng.integers(0, 256, size=2))
        thrust = float(rng.choice([0.0, rng.uniform(0.0, 1.0)]))
        frame = attitude_target_frame(ours, boot_ms, system, component, 0b111, q, thrust)
        expected = pack(
            theirs,
            mavlink.MAVLink_set_attitude_target_message(
                boot_ms, system, component, 0b111, q, 0.0, 0.0, 0.0, thrust
            ),
        )
        assert frame == expected
        assert ours.seq == theirs.seq
    assert decode_frames(frame)[0].thrust == pytest.approx(thrust)
    signer = mavlink.MAVLink(None, 255, 190)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signed = attitude_target_frame(signer, 1, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0.5)
    assert signed[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(signed) == 12 + signed[1] + 13
