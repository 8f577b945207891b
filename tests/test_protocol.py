"""The wire codec: golden bytes written out by hand from the spec, round trips, refusals."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from conftest import DATA, needs_shared

from replay import load_motion, wire
from replay.skeleton import Skeleton
from replay.wire import ProtocolError, SkeletonAssembler
from stream.sinks.osc import event_datagram, event_datagrams
from stream.sinks.zeromq import event_parts

POS = np.array([[1.0, 2.0, 3.0], [-0.5, 0.25, 100.0]])


def _tiny() -> Skeleton:
    return Skeleton(
        ("hips", "head"),
        np.array([-1, 0]),
        np.array([[0.0, 0, 0], [0, 1.5, 0]]),
        (("Xposition",), ()),
        np.array([False, True]),
    )


def _osc_string(s: str) -> bytes:
    b = s.encode() + b"\0"
    return b + b"\0" * (-len(b) % 4)


def test_frame_golden_bytes():
    parts = wire.encode_frame("walk", 7, 12, 120.0, 99, POS)
    assert parts[0] == b"mocap.frame.walk"
    assert parts[1] == (
        b'{"v":1,"type":"frame","stream":"walk","instance":7,"seq":12,"time":0.1,"fps":120.0,'
        b'"skeleton_id":99,"joints":2}'
    )
    assert parts[2] == struct.pack("<6f", 1.0, 2.0, 3.0, -0.5, 0.25, 100.0)
    msg = wire.decode_zmq(parts)
    assert (msg.stream, msg.instance, msg.seq, msg.time, msg.skeleton_id) == ("walk", 7, 12, 0.1, 99)
    np.testing.assert_array_equal(msg.positions, POS.astype(np.float32))


def test_skeleton_and_end_round_trip():
    h = wire.skeleton_header("walk", 7, _tiny(), 30.0, "cm", 0.01)
    parts = wire.encode_skeleton(h)
    assert parts[0] == b"mocap.skeleton.walk" and len(parts) == 2
    doc = json.loads(parts[1])
    assert doc["names"] == ["hips", "head"] and doc["parents"] == [-1, 0] and doc["unit"] == "cm"
    assert doc["offsets"] == [[0.0, 0.0, 0.0], [0.0, 1.5, 0.0]] and doc["end_site"] == [False, True]
    msg = wire.decode_zmq(parts)
    assert msg.skeleton_id == h["skeleton_id"] and msg.fps == 30.0 and msg.skeleton.names == ("hips", "head")
    # the id is a content hash: same content, same id; another skeleton, another id
    assert wire.skeleton_header("other", 1, _tiny(), 30.0, "cm", 0.01)["skeleton_id"] == h["skeleton_id"]
    moved = Skeleton(
        ("hips", "head"), np.array([-1, 0]), np.array([[0.0, 0, 0], [0, 1.6, 0]]), ((), ()), np.array([False, True])
    )
    assert wire.skeleton_header("walk", 7, moved, 30.0, "cm", 0.01)["skeleton_id"] != h["skeleton_id"]
    end = wire.decode_zmq(wire.encode_end("walk", 7, 41))
    assert (end.stream, end.instance, end.seq) == ("walk", 7, 41)
    assert wire.encode_end("walk", 7, 41)[1] == b'{"v":1,"type":"end","stream":"walk","instance":7,"seq":41}'


def test_event_golden_bytes():
    event = {"stream": "walk", "seq": 12, "time": 0.1, "cluster": 3, "score": -0.5}
    assert event_parts(event) == [
        b"keyframe.walk",
        b'{"stream":"walk","seq":12,"time":0.1,"cluster":3,"score":-0.5}',
    ]
    expected = (
        _osc_string("/keyframe") + _osc_string(",sifif") + _osc_string("walk") + struct.pack(">ifif", 12, 0.1, 3, -0.5)
    )
    assert event_datagram(event) == expected


def test_candidate_golden_bytes():
    candidate = {"type": "candidate", "stream": "walk", "instance": 7, "id": 3, "seq": 12, "time": 0.1}
    candidate |= {"cluster": 2, "score": None, "latency_frames": 4, "latency_ms": 1.5, "pose": [[0, 1, 2]]}
    assert event_parts(candidate) == [
        b"candidate.walk",
        b'{"type":"candidate","stream":"walk","instance":7,"id":3,"seq":12,"time":0.1,"cluster":2,"score":null,'
        b'"latency_frames":4,"latency_ms":1.5,"pose":[[0,1,2]]}',
    ]
    retract = {"type": "retract", "stream": "walk", "instance": 7, "id": 3, "seq": 16, "time": 0.13}
    assert event_parts(retract)[0] == b"candidate.walk"
    (dgram,) = event_datagrams(candidate)
    head = _osc_string("/candidate") + _osc_string(",siifif") + _osc_string("walk")
    assert dgram == head + struct.pack(">iifif", 3, 12, 0.1, 2, float("nan"))
    assert event_datagrams(retract) == [
        _osc_string("/candidate/retract") + _osc_string(",sii") + _osc_string("walk") + struct.pack(">ii", 3, 16)
    ]
    key = {"stream": "walk", "seq": 12, "time": 0.1, "cluster": 3, "score": -0.5, "candidate": 3, "moved": -4}
    keyframe, confirm = event_datagrams(key)
    assert keyframe == event_datagram(key)  # /keyframe as before candidates
    assert confirm == (
        _osc_string("/candidate/confirm") + _osc_string(",siii") + _osc_string("walk") + struct.pack(">iii", 3, 12, -4)
    )


def test_osc_frame_golden_bytes():
    blob = struct.pack("<6f", 1.0, 2.0, 3.0, -0.5, 0.25, 100.0)
    expected = (
        _osc_string("/mocap/frame")
        + _osc_string(",sifbii")
        + _osc_string("walk")
        + struct.pack(">if", 12, 0.1)
        + struct.pack(">i", len(blob))
        + blob
        + struct.pack(">ii", 7, 99)
    )
    dgram = wire.frame_osc("walk", 7, 12, 120.0, 99, POS)
    assert dgram == expected
    msg = wire.decode_osc(dgram, SkeletonAssembler())
    assert (msg.stream, msg.seq, msg.instance, msg.skeleton_id) == ("walk", 12, 7, 99)
    assert msg.time == pytest.approx(0.1)
    np.testing.assert_array_equal(msg.positions, POS.astype(np.float32))


@needs_shared
def test_big_skeletons_go_in_parts_that_fit_a_datagram():
    m = load_motion(DATA / "bvh" / "cmu_13_29.bvh")  # 38 joints: about 2.5 kB of JSON
    h = wire.skeleton_header("jumps", 5, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    dgrams = wire.skeleton_osc(h)
    assert len(dgrams) >= 2 and all(len(d) <= wire.OSC_SAFE_DATAGRAM for d in dgrams)
    asm = SkeletonAssembler()
    # parts may arrive out of order and twice; only the last one completes the skeleton
    order = list(reversed(dgrams)) + [dgrams[-1]]
    results = [wire.decode_osc(d, asm) for d in order[:-1]]
    assert all(r is None for r in results[:-1])
    done = results[-1]
    assert done.skeleton.names == m.skeleton.names and done.skeleton_id == h["skeleton_id"]
    np.testing.assert_allclose(done.skeleton.offsets, m.skeleton.offsets)
    # a frame of 118 joints fits, 119 does not
    assert len(wire.frame_osc("s", 1, 1, 30.0, 1, np.zeros((118, 3)))) <= wire.OSC_SAFE_DATAGRAM
    with pytest.raises(ValueError, match="over 1472"):
        wire.frame_osc("s", 1, 1, 30.0, 1, np.zeros((119, 3)))


@pytest.mark.parametrize(
    "parts, reason",
    [
        ([b"mocap.frame.walk"], "1 message part"),
        ([b"mocap.frame.walk", b"\xff\xfe", b""], "header is not JSON"),
        ([b"mocap.frame.walk", b"[1, 2]", b""], "not a JSON object"),
        ([b"mocap.frame.walk", b'{"v": 3, "type": "frame"}', b""], "protocol version 3"),
        ([b"mocap.skeleton.walk", b'{"v": 1, "type": "frame"}', b""], "does not match message type"),
        (
            [
                b"mocap.frame.walk",
                b'{"v":1,"type":"frame","stream":"walk","instance":1,"seq":0,"time":0,"skeleton_id":1,"joints":2}',
                b"\0" * 12,
            ],
            "payload of 12 bytes, expected 24",
        ),
        (
            [
                b"mocap.frame.walk",
                b'{"v":1,"type":"frame","stream":"walk","instance":1,"seq":0,"time":0,"skeleton_id":1,"joints":1}',
                struct.pack("<3f", 0, float("nan"), 0),
            ],
            "nan or inf",
        ),
        ([b"mocap.frame.walk", b'{"v":1,"type":"frame","stream":"walk"}', b""], "bad frame header"),
    ],
)
def test_refusals_are_one_line(parts, reason):
    with pytest.raises(ProtocolError, match=reason) as info:
        wire.decode_zmq(parts)
    assert "\n" not in str(info.value)


def test_osc_refusals():
    with pytest.raises(ProtocolError, match="not an OSC message"):
        wire.decode_osc(b"garbage!", SkeletonAssembler())
    bad = _osc_string("/mocap/frame") + _osc_string(",sif") + _osc_string("w") + struct.pack(">if", 1, 0.5)
    with pytest.raises(ProtocolError, match=r"unexpected OSC message /mocap/frame ,sif"):
        wire.decode_osc(bad, SkeletonAssembler())
