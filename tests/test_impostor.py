"""A second sender behind the vehicle's address (issue 10), judged without signing.

One honest sender over the emulator's own faulty channel (loss, reordering,
duplication, a blackout, a restart) must never read as two; two interleaved senders
must be proven within a few frames, and the second one's frames never used.
"""

from __future__ import annotations

import numpy as np

from madrc_offboard.impostor import (
    ADOPT_S,
    CLEAR_S,
    Evidence,
    Seen,
    SeriesWatch,
    TrackPoint,
    TrackWatch,
)
from sim_bridge.faults import FaultyChannel
from sim_bridge.scenario import Blackout, LinkDirection

FRAME_S = 1 / 150  # ~150 frames a second: positions, attitudes, heartbeats, status
CRC = 0x1234


def _frames(count: int, start_seq: int = 0, start_s: float = 0.0):
    """(seq, crc, time) of one sender; the CRC tells different contents apart."""
    return [
        ((start_seq + k) & 0xFF, (k * 7919) & 0xFFFF, start_s + k * FRAME_S) for k in range(count)
    ]


def _through(channel: FaultyChannel, frames):
    """The frames as the channel delivers them: late, twice, or never."""
    out = []
    for seq, crc, at in frames:
        channel.push((seq, crc), at)
        out += [(s, c, at) for s, c in channel.pop_due(at)]
    return out


def _judge(frames):
    watch, evidence, seen = SeriesWatch(), Evidence(), []
    for seq, crc, at in frames:
        kind, evident = watch.observe(seq, crc, at)
        seen.append(kind)
        if evident:
            evidence.add("series", at)
    return seen, evidence


def test_one_sender_over_a_bad_link_is_one_series():
    spec = LinkDirection(loss=0.2, reorder=0.05, duplicate=0.05, jitter_ms=3.0)
    blackout = (Blackout(start_s=40.0, duration_s=1.0),)
    channel = FaultyChannel(spec, blackout, np.random.default_rng(7))
    frames = _through(channel, _frames(15000))  # 100 s
    assert channel.stats.reordered > 300 and channel.stats.duplicated > 300
    seen, evidence = _judge(frames)
    assert seen.count(Seen.IN_SERIES) == len(frames)
    assert evidence.proven is None


def test_a_blackout_in_lockstep_is_a_gap_not_a_second_sender():
    """In lockstep a simulated second of blackout passes in a fraction of a wall second:
    the silence goes with the numbers skipped, at the series' own pace."""
    interval_s = 0.002
    before = [(k & 0xFF, k, k * interval_s) for k in range(300)]
    resumed_at = before[-1][2] + 150 * interval_s  # 150 frames lost in 0.3 s
    after = [((300 + 150 + k) & 0xFF, k, resumed_at + k * interval_s) for k in range(300)]
    seen, evidence = _judge(before + after)
    assert seen.count(Seen.IN_SERIES) == len(seen)
    assert evidence.proven is None


def test_a_restarted_sender_is_adopted_not_accused():
    before = _frames(300)  # numbers 0..43 of the last round are in use
    # a reboot: a second's silence, then the counter starts again at 0
    rebooted = _frames(300, start_seq=0, start_s=before[-1][2] + 1.0)
    seen, evidence = _judge(before + rebooted)
    assert evidence.proven is None
    assert seen.count(Seen.IN_SERIES) == len(seen)
    # a stream that goes on under another counter at once (a router's failover): used
    # once its predecessor has been silent for ADOPT_S
    switched = _frames(300, start_seq=170, start_s=before[-1][2] + FRAME_S)
    seen, evidence = _judge(before + switched)
    assert evidence.proven is None
    refused = seen.count(Seen.FOREIGN)
    assert 0 < refused <= ADOPT_S / FRAME_S + 2
    assert seen[-1] is Seen.IN_SERIES


def test_two_interleaved_senders_are_proven_within_a_few_frames():
    rng = np.random.default_rng(3)
    for trial in range(50):
        genuine = _frames(600, start_seq=int(rng.integers(256)))
        forged_start = int(rng.integers(256))
        frames = list(genuine[:150])
        forged_used = 0
        watch, evidence = SeriesWatch(), Evidence()
        for seq, crc, at in frames:
            watch.observe(seq, crc, at)
        # from here a second sender speaks too, a frame for every three of the vehicle's
        for k, (seq, crc, at) in enumerate(genuine[150:]):
            watch.observe(seq, crc, at)
            if k % 3 == 0:
                forged = ((forged_start + k // 3) & 0xFF, 0xBEEF, at + FRAME_S / 2)
                kind, evident = watch.observe(*forged)
                forged_used += kind is Seen.IN_SERIES
                if evident and evidence.add("series", forged[2]):
                    break
            else:
                continue
        assert evidence.proven is not None, trial
        assert "two MAVLink sequence series" in evidence.proven
        assert k <= 3 * 70, (trial, k)  # proven within WINDOW of the vehicle's frames
        assert forged_used <= 64, trial


def test_a_sender_that_reuses_the_vehicles_numbers_is_proven():
    """It numbers its frames as the vehicle's next ones: the vehicle's frames then
    come with numbers already used, and other contents."""
    watch, evidence = SeriesWatch(), Evidence()
    seq, at, kinds = 10, 0.0, []
    for k in range(40):
        for frame in ((seq & 0xFF, k, at), ((seq + 1) & 0xFF, 0xBEEF, at + 0.001)):  # + forger
            kind, evident = watch.observe(*frame)
            kinds.append(kind)
            if evident:
                evidence.add("series", frame[2])
        seq += 1
        at += FRAME_S
    assert evidence.proven is not None
    assert Seen.REUSED in kinds


def _track(count, noise_m, rng, step_at=None, step_m=0.0):
    """A vehicle crossing at 1 m/s, sampled at 50 Hz with uniform noise."""
    points = []
    for k in range(count):
        t = 0.02 * k
        position = np.array([1.0 * t, 0.2 * np.sin(t), -1.0]) + rng.uniform(-noise_m, noise_m, 3)
        if step_at is not None and k >= step_at:
            position[0] += step_m
        velocity = (1.0, 0.2 * np.cos(t), 0.0)
        points.append(TrackPoint(tuple(position), velocity, int(1000 * t), t))
    return points


def test_an_honest_track_is_never_held_back(rng):
    for noise_m in (0.005, 0.05):  # the seed's 5 mm, and a poor estimate of 5 cm
        watch = TrackWatch()
        verdicts = [watch.observe(p) for p in _track(5000, noise_m, rng)]
        assert all(accept for accept, _ in verdicts), noise_m
        assert not any(evident for _, evident in verdicts)


def test_an_estimator_reset_costs_one_sample_and_is_no_evidence(rng):
    watch = TrackWatch()
    verdicts = [watch.observe(p) for p in _track(400, 0.005, rng, step_at=200, step_m=0.5)]
    assert [k for k, (accept, _) in enumerate(verdicts) if not accept] == [200]
    assert not any(evident for _, evident in verdicts)


def test_a_second_position_stream_is_never_flown_and_is_proven(rng):
    """The issue's attack: plausible positions 30 cm off the truth, between the vehicle's."""
    watch, evidence = TrackWatch(), Evidence()
    proven_at = None
    for k, point in enumerate(_track(300, 0.005, rng)):
        accept, evident = watch.observe(point)
        assert accept or k >= 100
        if evident and evidence.add("track", point.arrived):
            proven_at = k
            break
        if k >= 100:
            x, y, z = point.position_m
            forged = TrackPoint((x + 0.3, y, z), point.velocity_m_s, point.boot_ms, point.arrived)
            accept, evident = watch.observe(forged)
            assert not accept  # never flown
            if evident and evidence.add("track", point.arrived):
                proven_at = k
                break
    assert proven_at is not None and proven_at <= 103
    assert "position streams disagree" in evidence.proven


def test_evidence_clears_after_a_quiet_while():
    evidence = Evidence()
    for k in range(3):
        evidence.add("series", 0.1 * k)
    assert evidence.proven is not None
    assert not evidence.clear_if_quiet(0.2 + CLEAR_S - 0.1)
    assert evidence.clear_if_quiet(0.2 + CLEAR_S + 0.1)
    assert evidence.proven is None
