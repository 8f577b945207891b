"""Whatever a peer sends, decoders raise only ProtocolError and the monitor counts it and goes on.

Each malformed class (tests/wire_garbage.py) is one decode error; the valid frames around it are
all processed. The soak runs a real ``kfm monitor`` over loopback.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from monitorproc import zmq_endpoint
from piped import PipeLines
from wire_garbage import FRAME_HEADER, PAYLOAD, osc_garbage, skeleton_header, zmq_garbage

from replay import load_motion, wire
from replay.data import DEMO_CLIP
from replay.wire import ProtocolError, SkeletonAssembler
from stream.live.monitor import Monitor
from stream.live.processor import ProcessorConfig
from stream.live.selector import ErrorParams
from stream.sources.osc import OscDecoder
from stream.sources.zeromq import decode_items

ZMQ_GARBAGE = zmq_garbage()
OSC_GARBAGE = osc_garbage()
KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or shutil.which("kfm")
TIMEOUT = 60


@pytest.mark.parametrize("name", list(ZMQ_GARBAGE))
def test_every_malformed_zmq_message_is_one_protocol_error(name):
    parts = ZMQ_GARBAGE[name]
    with pytest.raises(ProtocolError) as info:
        wire.decode_zmq(parts)
    assert "\n" not in str(info.value) and len(str(info.value)) < 300
    # the batched decoder gives the same verdict, alone and inside a run of valid frames
    good = [b"mocap.frame.walk", json.dumps(FRAME_HEADER).encode(), PAYLOAD]
    out = wire.decode_zmq_many([good, parts, good])
    assert isinstance(out[1], ProtocolError)
    assert all(isinstance(m, wire.FrameMessage) for m in (out[0], out[2]))


@pytest.mark.parametrize("name", list(OSC_GARBAGE))
def test_every_malformed_osc_datagram_is_one_protocol_error(name):
    with pytest.raises(ProtocolError) as info:
        wire.decode_osc(OSC_GARBAGE[name], SkeletonAssembler())
    assert "\n" not in str(info.value)


def test_valid_skeleton_and_frame_still_decode():
    sk = wire.decode_zmq(wire.encode_skeleton(skeleton_header()))
    assert sk.fps == 120.0 and sk.skeleton.n_joints == 2
    fr = wire.decode_zmq([b"mocap.frame.walk", json.dumps(FRAME_HEADER).encode(), PAYLOAD])
    assert fr.seq == 3 and fr.positions.shape == (2, 3)


def test_osc_skeleton_assembly_is_bounded_per_stream_and_in_count():
    asm = SkeletonAssembler()
    for k in range(wire.MAX_ASSEMBLING):
        assert asm.add(f"s{k}", 1, 1, 0, 2, "{") is None
    with pytest.raises(ProtocolError, match="dropped stream 's0'"):
        asm.add("one too many", 1, 1, 0, 2, "{")
    assert len(asm._parts) == wire.MAX_ASSEMBLING
    asm = SkeletonAssembler()
    with pytest.raises(ProtocolError, match="exceed"):
        for k in range(1000):
            asm.add("big", 1, 1, k, 1000, "x" * 2000)


def _valid_messages(n: int, stream: str = "walk"):
    m = load_motion(DEMO_CLIP)
    header = wire.skeleton_header(stream, 5, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    frames = [wire.encode_frame(stream, 5, k, m.fps, header["skeleton_id"], m.positions[k]) for k in range(n)]
    return wire.encode_skeleton(header), frames, wire.encode_end(stream, 5, n - 1)


def test_monitor_counts_each_bad_message_once_and_processes_every_valid_frame():
    skeleton, frames, end = _valid_messages(300)
    garbage = list(ZMQ_GARBAGE.values())
    batch, k = [skeleton], 0
    for i, f in enumerate(frames):
        batch.append(f)
        if i % 4 == 0 and k < len(garbage):
            batch.append(garbage[k])
            k += 1
    batch += garbage[k:] + [end]
    lines: list[str] = []
    monitor = Monitor(ProcessorConfig())
    for start in range(0, len(batch), 37):  # in drains of any size
        handle_zmq(monitor, [(parts, 0.0) for parts in batch[start : start + 37]], lines)
    c = monitor.counts
    assert c.frames == 300 and c.decode_errors == len(garbage) and c.ended == 1
    assert (c.no_skeleton, c.late, c.gaps, c.errors, c.refused) == (0, 0, 0, 0, 0)
    assert all("\n" not in line for line in lines) and len(lines) <= 2 * Monitor.WARN_FIRST


def handle_zmq(monitor: Monitor, batch: list, lines: list[str] | None = None) -> list:
    """``(parts, arrival)`` pairs decoded as the ZeroMQ source decodes them, handled by ``monitor``:
    its events, and the problems it said added to ``lines``."""
    out = monitor.handle(decode_items(batch))
    if lines is not None:
        lines += out.problems
    return out.events


def test_monitor_counts_malformed_osc_and_goes_on():
    m = load_motion(DEMO_CLIP)
    header = wire.skeleton_header("walk", 5, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    valid = wire.skeleton_osc(header) + [
        wire.frame_osc("walk", 5, k, m.fps, header["skeleton_id"], m.positions[k]) for k in range(50)
    ]
    garbage = list(OSC_GARBAGE.values())
    mixed = valid[:-50]
    for k, frame in enumerate(valid[-50:]):
        mixed += [frame] + ([garbage[k]] if k < len(garbage) else [])
    monitor = Monitor(ProcessorConfig())
    monitor.handle(OscDecoder()([(d, 0.0) for d in mixed]))
    assert monitor.counts.frames == 50
    assert monitor.counts.decode_errors == len(garbage)


def test_a_skeleton_the_processor_cannot_take_is_refused_and_counted():
    from replay.skeleton import Skeleton

    tiny = Skeleton(
        ("a", "b"), np.array([-1, 0]), np.array([[0.0, 0, 0], [0, 1, 0]]), ((), ()), np.array([False, True])
    )
    header = wire.skeleton_header("tiny", 1, tiny, 120.0, "m", 1.0)
    frame = wire.encode_frame("tiny", 1, 0, 120.0, header["skeleton_id"], np.zeros((2, 3)))
    lines: list[str] = []
    monitor = Monitor(ProcessorConfig())
    handle_zmq(monitor, [(wire.encode_skeleton(header), 0.0), (frame, 0.0)], lines)
    # the skeleton and the frame after it: both refused, the frame said with the reason, not as waiting
    assert monitor.counts.refused == 2 and monitor.counts.no_skeleton == 0 and "no LRI features" in lines[0]
    reason = lines[0].split(": ", 2)[2]
    assert lines[1] == f"stream 'tiny': frame 0 refused with its skeleton (skeleton refused: {reason})"
    handle_zmq(monitor, [(wire.encode_skeleton(header), 0.0)] * 3, lines)  # its re-sends: counted once already
    assert monitor.counts.refused == 2 and len(lines) == 2
    parents = np.r_[-1, 0, np.arange(0, 3998)]  # two chains from the root
    offsets = np.where(np.arange(4000)[:, None] % 2 == 0, [1.0, 1, 0], [-1.0, 1, 0])
    big = Skeleton(tuple(f"j{k}" for k in range(4000)), parents, offsets, ((),) * 4000, np.zeros(4000, dtype=bool))
    handle_zmq(monitor, [(wire.encode_skeleton(wire.skeleton_header("big", 1, big, 10_000.0, "m", 1.0)), 0.0)], lines)
    assert monitor.counts.refused == 3 and "MiB of buffers" in lines[-1]


def test_a_stream_whose_processor_fails_is_counted_and_restarted_from_its_next_frame():
    skeleton, frames, _ = _valid_messages(200)
    lines: list[str] = []
    monitor = Monitor(ProcessorConfig())
    handle_zmq(monitor, [(skeleton, 0.0)] + [(f, 0.0) for f in frames[:100]], lines)

    def broken(*args, **kwargs):
        raise FloatingPointError("injected")

    first = monitor.streams["walk"].processor
    first.learn_many = broken
    handle_zmq(monitor, [(f, 0.0) for f in frames[100:110]], lines)  # one batch: it fails whole
    c = monitor.counts
    assert (c.errors, c.restarts) == (1, 1) and monitor.streams["walk"].processor is not first
    assert lines[-1] == (
        "stream 'walk': processing failed (FloatingPointError: injected); frames 100-109 lost, "
        "restarted from the next with the skeleton it has"
    )
    # no skeleton needed: the next frames go to the new processor
    handle_zmq(monitor, [(f, 0.0) for f in frames[110:]], lines)
    assert (
        c.no_skeleton == 0 and monitor.streams["walk"].frames == 190 and monitor.streams["walk"].processor.frames == 90
    )
    assert "restarts 1" in monitor.summary()


def test_monitor_soak_against_garbage_over_loopback_stays_up_with_exact_counts():
    """A real kfm monitor; one sender interleaves every malformed class and random bytes with valid frames
    (ZeroMQ keeps one sender's order); the final count line is exact."""
    import zmq

    rng = np.random.default_rng(7)
    skeleton, frames, end = _valid_messages(471)

    def noise(n: int) -> bytes:
        return bytes(rng.integers(0, 256, n, dtype=np.uint8))

    # random bytes behind the topics the monitor subscribes to (others never reach it: ZeroMQ filters them)
    topics = [b"mocap.frame.walk", b"mocap.skeleton.walk", b"mocap.end.walk", b"mocap.x"]
    garbage = list(ZMQ_GARBAGE.values()) + [
        [topics[k % 4] + noise(k % 3)] + [noise(int(rng.integers(0, 300))) for _ in range(int(rng.integers(0, 4)))]
        for k in range(200)
    ]
    monitor = subprocess.Popen(
        [
            KFM,
            "monitor",
            "--zmq",
            "tcp://127.0.0.1:0",
            "--events",
            "tcp://127.0.0.1:0",
            "--until-end",
            "--stats-every",
            "0",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    ctx = zmq.Context()
    said = PipeLines(monitor.stderr)  # nothing read ahead lost, as readline() then communicate() loses it
    try:
        endpoint = zmq_endpoint(said, TIMEOUT)
        pub = ctx.socket(zmq.XPUB)
        pub.setsockopt(zmq.LINGER, 5000)
        pub.connect(endpoint)
        assert pub.poll(TIMEOUT * 1000), "the monitor never subscribed"
        pub.recv()
        # only messages whose topic starts with the monitor's subscription reach it: count those
        reach = [g for g in garbage if g and g[0].startswith(b"mocap.")]
        stray = [g for g in garbage if not (g and g[0].startswith(b"mocap."))]
        assert len(reach) == len(ZMQ_GARBAGE) - 1 + 200  # all but the "random bytes" class, whose topic is noise
        pub.send_multipart(skeleton)
        k = 0
        for i, f in enumerate(frames):
            pub.send_multipart(f)
            if k < len(garbage) and i % 2 == 0:
                pub.send_multipart(garbage[k])
                k += 1
        for g in garbage[k:]:
            pub.send_multipart(g)
        pub.send_multipart(end)
        monitor.wait(TIMEOUT)
        err = said.rest(TIMEOUT)
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait(30)
        ctx.destroy(linger=0)
    assert monitor.returncode == 0, err
    summary = err.strip().splitlines()[-1]
    counts = dict(re.findall(r"(\w+) (\d+)", summary))
    assert counts["frames"] == "471" and counts["decode_errors"] == str(len(reach)), (summary, len(stray))
    assert counts["ended"] == "1" and counts["gaps"] == "0" and counts["errors"] == "0"
    assert "Traceback" not in err


def test_a_fault_in_one_streams_processor_costs_it_the_open_segment_and_leaves_the_others_untouched():
    """Three performers; the middle one's processor raises once mid-take. Its committed keys stand, its
    keys resume from the next frames with no new skeleton, and the other two give exactly the events they
    give without the fault."""
    m = load_motion(DEMO_CLIP)
    n, fault = 3 * m.n_frames, 700  # the walk three times over; the batch holding frame 700 fails
    headers = {s: wire.skeleton_header(s, 1, m.skeleton, m.fps, m.unit, m.metres_per_unit) for s in "abc"}

    def run(inject: bool):
        monitor = Monitor(ProcessorConfig(max_latency=0.5))
        events = monitor.handle([(wire.decode_zmq(wire.encode_skeleton(h)), 0.0) for h in headers.values()]).events
        if inject:
            real = monitor.streams["b"].processor.learn_many

            def faulty(positions, seq=None, *args):
                if seq is not None and seq[0] <= fault <= seq[-1]:
                    raise IndexError("injected")
                return real(positions, seq, *args)

            monitor.streams["b"].processor.learn_many = faulty
        for lo in range(0, n, 8):  # batches of 8 frames, as a busy socket delivers them
            items = []
            for s, h in headers.items():
                seq = np.arange(lo, min(lo + 8, n))
                positions = m.positions[seq % m.n_frames].astype(np.float32)
                frames = wire.FramesMessage(s, 1, lo, lo / m.fps, m.fps, h["skeleton_id"], positions)
                items.append((frames, 0.0))
            events += monitor.handle(items).events
        for s in headers:
            events += monitor.handle([(wire.EndMessage(s, 1, n - 1), 0.0)]).events
        return monitor, events

    def keys(events, stream):
        return [
            {k: v for k, v in e.to_json().items() if k not in ("latency_ms", "arrival")}
            for e in events
            if e.stream == stream
        ]

    clean, reference = run(False)
    faulted, events = run(True)
    assert (faulted.counts.errors, faulted.counts.restarts, faulted.counts.no_skeleton) == (1, 1, 0)
    for s in "ac":
        assert keys(events, s) == keys(reference, s)
    ref_b = [e["seq"] for e in keys(reference, "b")]
    got_b = [e["seq"] for e in keys(events, "b")]
    before = [k for k in got_b if k < fault - 8]  # committed before the fault: they stand
    assert before == [k for k in ref_b if k <= before[-1]]
    after = [k for k in got_b if k > fault]
    assert after and after[0] < fault + 8 + 60 and after[-1] == n - 1  # resumed within the bound, to the end
    span = int(ErrorParams().max_span * m.fps)
    assert np.diff(after).max() <= span
    lost = [k for k in ref_b if before[-1] < k <= fault + 8]  # the open segment's keys
    print(f"\nkeys of b: {len(ref_b)} without the fault, {len(got_b)} with; lost {lost}, first after {after[0]}")
    assert len(lost) <= 3, lost
