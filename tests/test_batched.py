"""Many frames per message (protocol version 2's ``frames``): golden bytes over ZeroMQ and OSC,
refusals of one line, the monitor's events the same however the frames were batched, its counts
for late, lost and foreign batches, what is left unread counted by frame, and the replayer sending
batches only when frames are due together."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from golden import events as golden_events
from test_protocol import _osc_string

from replay import load_motion, wire
from replay.data import DEMO_CLIP
from replay.playback import Replayer
from replay.wire import MAX_BATCH, FrameMessage, FramesMessage, ProtocolError, SkeletonAssembler
from replay.wire.osc import frames_in as osc_frames_in
from replay.wire.zeromq import frames_in
from stream.live.config import CandidateConfig
from stream.live.model import InlineFitter
from stream.live.monitor import Monitor
from stream.live.processor import ProcessorConfig
from stream.live.selector import ErrorParams

POS = np.array([[[1.0, 2.0, 3.0], [-0.5, 0.25, 100.0]], [[4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]])


def test_zmq_frames_golden_bytes():
    parts = wire.encode_frames("walk", 7, 12, 120.0, 99, POS)
    assert parts[0] == b"mocap.frame.walk"  # the frame topic: a subscriber to a stream's frames gets both forms
    assert parts[1] == (
        b'{"v":2,"type":"frames","stream":"walk","instance":7,"seq":12,"count":2,"time":0.1,"fps":120.0,'
        b'"skeleton_id":99,"joints":2}'
    )
    assert parts[2] == struct.pack("<12f", 1, 2, 3, -0.5, 0.25, 100, 4, 5, 6, 7, 8, 9)
    msg = wire.decode_zmq(parts)
    assert isinstance(msg, FramesMessage)
    assert (msg.stream, msg.instance, msg.seq, msg.time, msg.fps, msg.skeleton_id) == ("walk", 7, 12, 0.1, 120.0, 99)
    np.testing.assert_array_equal(msg.positions, POS.astype(np.float32))
    assert frames_in(parts) == 2 and frames_in(wire.encode_frame("walk", 7, 12, 120.0, 99, POS[0])) == 1
    assert frames_in(wire.encode_end("walk", 7, 12)) == 0


def test_osc_frames_golden_bytes_and_as_many_as_fit_a_datagram():
    blob = POS.astype("<f4").tobytes()
    expected = (
        _osc_string("/mocap/frames")
        + _osc_string(",sifbiii")
        + _osc_string("walk")
        + struct.pack(">if", 12, 0.1)
        + struct.pack(">i", len(blob))
        + blob
        + struct.pack(">iii", 7, 99, 2)
    )
    assert wire.frames_osc("walk", 7, 12, 120.0, 99, POS) == [expected]
    msg = wire.decode_osc(expected, SkeletonAssembler())
    assert isinstance(msg, FramesMessage) and (msg.seq, msg.instance, msg.skeleton_id) == (12, 7, 99)
    np.testing.assert_array_equal(msg.positions, POS.astype(np.float32))
    assert osc_frames_in(expected) == 2
    # 36 joints (the demo clip's, end sites too): three frames in a datagram, a last one alone a /mocap/frame
    m = load_motion(DEMO_CLIP)
    dgrams = wire.frames_osc("walk", 7, 0, m.fps, 99, m.positions[:7])
    assert all(len(d) <= wire.OSC_SAFE_DATAGRAM for d in dgrams) and len(dgrams) == 3
    decoded = [wire.decode_osc(d, SkeletonAssembler()) for d in dgrams]
    assert [type(d) for d in decoded] == [FramesMessage, FramesMessage, FrameMessage]
    assert [d.seq for d in decoded] == [0, 3, 6]
    np.testing.assert_array_equal(
        np.concatenate([d.positions.reshape(-1, m.skeleton.n_joints, 3) for d in decoded]),
        m.positions[:7].astype(np.float32),
    )


def _header(**change) -> bytes:
    h = {"v": 2, "type": "frames", "stream": "walk", "instance": 1, "seq": 0, "count": 2, "time": 0}
    h |= {"fps": 120.0, "skeleton_id": 1, "joints": 1} | change
    return json.dumps({k: v for k, v in h.items() if v is not None}).encode()


@pytest.mark.parametrize(
    "header, payload, reason",
    [
        (_header(v=1), b"\0" * 24, "batched frames are version 2"),
        (_header(count=0), b"", "count 0: expected a whole number from 1 to 1024"),
        (_header(count=MAX_BATCH + 1), b"", "count 1025"),
        (_header(count=3), b"\0" * 24, "payload of 24 bytes, expected 36 for 3 frames of 1 joints"),
        (_header(seq=2**53), b"\0" * 24, "the last frame's seq passes"),
        (_header(fps=None), b"\0" * 24, "frame rate None is not a number"),
        (_header(fps=0.001), b"\0" * 24, "frame rate 0.001 Hz is outside"),
        (_header(joints=4096, count=1024), b"", "over 16777216 bytes"),
        (_header(), struct.pack("<6f", 0, 0, 0, 0, float("inf"), 0), "frame 1 of 2: positions contain nan or inf"),
        (_header(v=3), b"", "protocol version 3, expected 1 or 2"),
    ],
)
def test_batch_refusals_are_one_line(header, payload, reason):
    with pytest.raises(ProtocolError, match=reason) as info:
        wire.decode_zmq([b"mocap.frame.walk", header, payload])
    assert "\n" not in str(info.value)
    # decoded with others, the batch is its own error and the frames around it are kept
    good = wire.encode_frame("walk", 1, 5, 120.0, 1, np.zeros((1, 3)))
    out = wire.decode_zmq_many([good, [b"mocap.frame.walk", header, payload], good])
    assert isinstance(out[0], FrameMessage) and isinstance(out[1], ProtocolError) and isinstance(out[2], FrameMessage)


def test_osc_batch_refusals():
    def dgram(count: int, blob: bytes) -> bytes:
        return wire.osc.message(
            "/mocap/frames",
            [("s", "walk"), ("i", 0), ("f", 0.0), ("b", blob), ("i", 1), ("i", 1), ("i", count)],
        )

    for d, reason in [
        (dgram(0, b"\0" * 24), "count 0"),
        (dgram(3, b"\0" * 24), "frames blob of 24 bytes is not 3 frames"),
        (dgram(2, struct.pack("<6f", 0, float("nan"), 0, 0, 0, 0)), "frame 0 of 2: positions contain nan"),
    ]:
        with pytest.raises(ProtocolError, match=reason) as info:
            wire.decode_osc(d, SkeletonAssembler())
        assert "\n" not in str(info.value)


def _messages(m, sizes) -> list[list[bytes]]:
    """The clip as ZeroMQ messages of the given numbers of frames (a 1 is a version-1 frame message)."""
    h = wire.skeleton_header("walk", 0, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    out, seq = [wire.encode_skeleton(h)], 0
    for n in sizes:
        block = m.positions[seq : seq + n]
        if n == 1:
            out.append(wire.encode_frame("walk", 0, seq, m.fps, h["skeleton_id"], block[0]))
        else:
            out.append(wire.encode_frames("walk", 0, seq, m.fps, h["skeleton_id"], block))
        seq += n
    return out + [wire.encode_end("walk", 0, seq - 1)]


def sizes_of(messages) -> list[int]:
    """Every frame's seq in the messages (a batch's header says how many it holds)."""
    return [i for parts in messages for i in range(frames_in(parts))]


def _monitor_events(messages, per_handle: int) -> list[dict]:
    monitor = Monitor(ProcessorConfig(selector=ErrorParams(), candidates=CandidateConfig()), fitter=InlineFitter())
    decoded = wire.decode_zmq_many(messages)
    events = []
    for lo in range(0, len(decoded), per_handle):  # as the loop hands over what one drain read
        events += monitor.handle([(d, 0.0) for d in decoded[lo : lo + per_handle]]).events
    assert monitor.counts.frames == len(sizes_of(messages)) and monitor.counts.decode_errors == monitor.counts.gaps == 0
    return [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in events]


def test_the_events_do_not_depend_on_how_frames_were_batched():
    m = load_motion(DEMO_CLIP)
    T = m.n_frames
    expected = golden_events("error")  # frame by frame into the processor: what the golden file pins
    rng = np.random.default_rng(3)
    sizes = rng.integers(1, 90, size=200)
    mixed = sizes[: np.searchsorted(np.cumsum(sizes), T)].tolist()
    mixed.append(T - sum(mixed))
    for sizes, per_handle in [([1] * T, 1), ([1] * T, 64), ([64] * 7 + [T - 448], 1), ([T], 1), (mixed, 3)]:
        assert _monitor_events(_messages(m, sizes), per_handle) == expected, (sizes[:5], per_handle)


def test_late_lost_and_foreign_batches_are_counted_by_frame():
    m = load_motion(DEMO_CLIP)
    monitor = Monitor(ProcessorConfig(), fitter=InlineFitter())
    h = wire.skeleton_header("walk", 4, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    sid = h["skeleton_id"]

    def batch(seq, n, instance=4, skeleton_id=sid):
        return FramesMessage("walk", instance, seq, seq / m.fps, m.fps, skeleton_id, m.positions[seq : seq + n])

    items = [batch(0, 10)]  # before its skeleton: waits
    items += [wire.decode_zmq(wire.encode_skeleton(h)), batch(0, 10), batch(5, 10)]  # 5 late, 5 new
    items += [batch(20, 10), batch(25, 3), batch(40, 5, skeleton_id=sid + 1), batch(40, 5, instance=5)]
    monitor.handle([(i, 0.0) for i in items])
    c = monitor.counts
    assert (c.no_skeleton, c.late, c.gaps, c.unknown_skeleton, c.frames) == (10 + 5, 5 + 3, 5, 5, 25)
    assert monitor.streams["walk"].last_seq == 29


class _Recording:
    def __init__(self):
        self.sent: list[tuple[int, int]] = []  # (first seq, frames) per message

    def wait_for_subscriber(self, timeout):
        return True

    def skeleton(self, header):
        pass

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None):
        assert positions.shape == (36, 3)  # the demo clip: 31 joints and 5 end sites
        self.sent.append((seq, 1))

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None):
        assert positions.ndim == 3 and positions.shape[1:] == (36, 3)
        self.sent.append((seq, len(positions)))
        self.last = positions

    def end(self, stream, instance, seq):
        self.end_seq = seq


def test_the_replayer_batches_only_frames_due_together():
    m = load_motion(DEMO_CLIP)
    fast = _Recording()
    Replayer(m, fast, speed=0, loop=True, frames=1000).run()
    assert [n for _, n in fast.sent] == [64] * 15 + [40] and fast.end_seq == 999
    assert [s for s, _ in fast.sent] == list(range(0, 1000, 64))
    # the loop wraps: the last batch, frames 960..999, is the clip's frames modulo its length
    np.testing.assert_array_equal(fast.last, m.positions[(960 + np.arange(40)) % m.n_frames].astype(np.float32))
    single = _Recording()
    Replayer(m, single, speed=0, frames=100, batch=1).run()
    assert single.sent == [(s, 1) for s in range(100)]
    paced = _Recording()
    Replayer(m, paced, speed=20.0, frames=50).run()  # on schedule: frames one by one (a stall may batch a few)
    assert sum(n for _, n in paced.sent) == 50 and np.mean([n == 1 for _, n in paced.sent]) > 0.5
    with pytest.raises(ValueError, match="batch must be 1 to 1024"):
        Replayer(m, paced, batch=0)


def test_batches_over_real_sockets_give_the_same_events():
    """kfm replay's senders at --speed 0 (batches) into the monitor's own sources, on loopback."""
    import select
    import threading
    import time

    import zmq

    from replay.playback import OscSender, ZmqSender
    from stream.sources import OscConfig, ZmqConfig

    m = load_motion(DEMO_CLIP)
    expected = [e | {"instance": 1} for e in golden_events("error")]
    context = zmq.Context()
    for kind in ("zmq", "osc"):
        source = (ZmqConfig("tcp://127.0.0.1:0") if kind == "zmq" else OscConfig(0)).open(context)

        def replay(kind=kind, address=source.address):
            if kind == "zmq":  # the subscription reaches it while the monitor's side polls (below)
                sender = ZmqSender(address, context=context, block=True)
                if not sender.wait_for_subscriber(30):
                    sender.close(linger=0)
                    return
            else:
                sender = OscSender("127.0.0.1", address)
            Replayer(m, sender, stream="walk", speed=0, instance=1).run()
            sender.close(linger=5)

        thread = threading.Thread(target=replay)
        thread.start()
        monitor = Monitor(ProcessorConfig(selector=ErrorParams(), candidates=CandidateConfig()), fitter=InlineFitter())
        events: list = []
        deadline = time.monotonic() + 60
        try:
            while not monitor.all_ended() and time.monotonic() < deadline:
                poll = source.pollable()
                ready = poll.poll(500) if kind == "zmq" else select.select([poll], [], [], 0.5)[0]
                if ready:
                    events += monitor.handle(source.receive(256)).events
        finally:
            thread.join(60)
            source.close()
        assert monitor.counts.frames == m.n_frames and monitor.counts.decode_errors == 0, (kind, monitor.counts)
        got = [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in events]
        assert got == expected, kind
    context.term()


def _viewed_rates(times, sizes) -> tuple[np.ndarray, np.ndarray]:
    """The rates a watched monitor reports for the demo clip in batches of ``sizes`` frames, each
    processed at its time in ``times`` (s, its clock then), and those times."""
    m = load_motion(DEMO_CLIP)
    now = [0.0]
    monitor = Monitor(ProcessorConfig(), fitter=InlineFitter(), watched=True, clock=lambda: now[0])
    h = wire.skeleton_header("walk", 0, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    monitor.handle([(wire.decode_zmq(wire.encode_skeleton(h)), 0.0)])
    rates, seq = [], 0
    for t, n in zip(times, sizes):
        now[0] = t
        batch = FramesMessage(
            "walk", 0, seq, seq / m.fps, m.fps, h["skeleton_id"], m.positions[seq % 400 : seq % 400 + n]
        )
        rates += [o.rate for o in monitor.handle([(batch, t)]).observations if type(o).__name__ == "Timed"]
        seq += n
    return np.array(rates), np.asarray(times, dtype=float)


def test_the_viewed_rate_is_the_last_half_seconds_not_a_spike_between_two_batches():
    # a frame every 1/120 s, but every other one processed a microsecond after the one before it (two
    # messages read in one turn): one frame over the gap made 1,000,000 frames/s there, and the
    # viewer's plot, scaled to that, drew its line along the axis
    times = [(i - i % 2) / 120 + (i % 2) * 1e-6 for i in range(240)]
    rates, t = _viewed_rates(times, [1] * 240)
    steady = np.isfinite(rates)
    assert not steady[t < 0.5].any() and steady[t >= 0.5 + 2 / 120].all()  # none until there is half a second
    assert np.allclose(rates[steady], 120, rtol=0.05), rates[steady]
    # a thousand batches a second and more: the record of recent batches fills before half a second
    fast = np.arange(1500) / 5000  # 5,000 batches of 2 frames a second: 10,000 frames/s
    rates, _ = _viewed_rates(fast, [2] * 1500)
    assert np.isnan(rates[:1023]).all() and np.allclose(rates[1023:], 10_000, rtol=1e-6)
