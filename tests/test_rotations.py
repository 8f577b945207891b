"""Rotations on the wire: a skeleton that says its frames carry local rotations, frames that carry
them (golden bytes, refusals), the monitor holding a stream to what its skeleton said, and takes
recorded as a standard rotation BVH whose reading gives the source's positions and local rotations
back (BVH and ASF/AMC replays); a position-only stream still records as positions."""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import CMU_AMC
from test_export import BLENDER_PYTHON, VALIDATOR, blender, needs_blender, needs_validator

from replay import load_motion, read_bvh, wire
from replay.data import DEMO_CLIP
from replay.playback import Replayer, ZmqSender
from replay.wire import FrameMessage, FramesMessage, ProtocolError
from stream.live.config import CandidateConfig
from stream.live.model import InlineFitter
from stream.live.monitor import Monitor
from stream.live.processor import ProcessorConfig
from stream.loop import LoopConfig, ServingThread
from stream.sinks import RecorderConfig
from stream.sources import ZmqConfig

TIMEOUT = 60.0
POS = np.array([[1.0, 2.0, 3.0], [-0.5, 0.25, 100.0]])
ROT = np.array([[0.0, 0.0, 0.0, 1.0], [0.6, 0.0, 0.0, 0.8]])


def test_frames_with_rotations_golden_bytes():
    parts = wire.encode_frame("walk", 7, 12, 120.0, 99, POS, ROT)
    assert len(parts) == 4 and parts[1].endswith(b',"joints":2,"rotations":true}')
    assert parts[3] == struct.pack("<8f", 0, 0, 0, 1, 0.6, 0, 0, 0.8)
    msg = wire.decode_zmq(parts)
    np.testing.assert_array_equal(msg.rotations, ROT.astype(np.float32))
    assert wire.encode_frame("walk", 7, 12, 120.0, 99, POS)[1].endswith(b'"joints":2}')  # without: as before
    batch = wire.decode_zmq(wire.encode_frames("walk", 7, 12, 120.0, 99, np.stack([POS, POS]), np.stack([ROT, ROT])))
    assert isinstance(batch, FramesMessage) and batch.rotations.shape == (2, 2, 4)
    # many at once: the same as one by one
    many = wire.decode_zmq_many([wire.encode_frame("walk", 7, s, 120.0, 99, POS, ROT) for s in range(3)])
    assert all(isinstance(m, FrameMessage) and np.array_equal(m.rotations, ROT.astype(np.float32)) for m in many)


def test_the_skeleton_says_its_frames_carry_rotations():
    m = load_motion(DEMO_CLIP)
    h = wire.skeleton_header("walk", 1, m.skeleton, m.fps, m.unit, m.metres_per_unit, rotations=True)
    assert h["rotations"] == "local-xyzw" == wire.ROTATIONS
    assert wire.decode_zmq(wire.encode_skeleton(h)).rotations
    plain = wire.skeleton_header("walk", 1, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    assert "rotations" not in plain and not wire.decode_zmq(wire.encode_skeleton(plain)).rotations
    assert plain["skeleton_id"] == h["skeleton_id"]
    with pytest.raises(ProtocolError, match="rotations 'euler': expected 'local-xyzw'"):
        wire.decode_zmq(wire.encode_skeleton(h | {"rotations": "euler"}))
    assert wire.decode_zmq(wire.encode_skeleton(h)).offsets_fixed  # the default: positions follow the rotations
    moving = wire.skeleton_header("walk", 1, m.skeleton, m.fps, m.unit, m.metres_per_unit, True, offsets_fixed=False)
    assert moving["offsets_fixed"] is False and not wire.decode_zmq(wire.encode_skeleton(moving)).offsets_fixed
    with pytest.raises(ProtocolError, match="offsets_fixed 0: expected true or false"):
        wire.decode_zmq(wire.encode_skeleton(h | {"offsets_fixed": 0}))


@pytest.mark.parametrize(
    "rotations, reason",
    [
        (struct.pack("<8f", 0, 0, 0, 1, 0.6, 0, 0, 0.9), "joint 1 is not a unit quaternion"),
        (struct.pack("<8f", 0, 0, 0, 1, float("nan"), 0, 0, 1), "joint 1 is not a unit quaternion"),
        (b"\0" * 16, "rotations of 16 bytes, expected 32"),
        (None, "frame has 3 parts, expected 4"),
    ],
)
def test_rotation_refusals_are_one_line(rotations, reason):
    parts = wire.encode_frame("walk", 7, 12, 120.0, 99, POS, ROT)
    parts = parts[:3] if rotations is None else parts[:3] + [rotations]
    with pytest.raises(ProtocolError, match=reason) as info:
        wire.decode_zmq(parts)
    assert "\n" not in str(info.value)
    header = json.loads(parts[1]) | {"rotations": "yes"}
    with pytest.raises(ProtocolError, match="rotations 'yes': expected true or false"):
        wire.decode_zmq([parts[0], json.dumps(header).encode(), parts[2]])


def test_a_stream_keeps_to_what_its_skeleton_said():
    m = load_motion(DEMO_CLIP)
    monitor = Monitor(ProcessorConfig(), fitter=InlineFitter())
    h = wire.skeleton_header("walk", 1, m.skeleton, m.fps, m.unit, m.metres_per_unit, rotations=True)
    sid = h["skeleton_id"]
    q = m.rotations.astype(np.float32)
    items = [wire.decode_zmq(wire.encode_skeleton(h))]
    items += [FrameMessage("walk", 1, 0, 0.0, sid, m.positions[0].astype(np.float32), q[0])]
    items += [FrameMessage("walk", 1, 1, 0.0, sid, m.positions[1].astype(np.float32))]  # lacks them
    items += [FramesMessage("walk", 1, 2, 0.0, m.fps, sid, m.positions[2:5].astype(np.float32), q[2:5])]
    warnings = monitor.handle([(i, 0.0) for i in items]).problems
    assert (monitor.counts.frames, monitor.counts.decode_errors) == (4, 1)
    assert any("frame 1 lacks rotations; its skeleton says its frames carry rotations" in w for w in warnings)


def _replayed(motion, rotations: bool, **serving) -> ServingThread:
    """``motion`` replayed as stream ``take`` over ZeroMQ, unpaced, into a monitor serving in this
    process (ServingThread with ``serving``), which has seen the stream end and stopped."""
    served = ServingThread(
        sources=[ZmqConfig("tcp://127.0.0.1:0")], loop=LoopConfig(until_end=True, stats_every=0), **serving
    )
    bound = served.start(TIMEOUT)
    sender = ZmqSender(bound["zmq"], block=True)
    assert sender.wait_for_subscriber(TIMEOUT)
    Replayer(motion, sender, stream="take", speed=0, rotations=rotations).run()
    sender.close()
    assert served.join(TIMEOUT), "the monitor did not see the end"
    served.stop()
    return served


def _record(motion, tmp_path, rotations: bool, export_gltf: bool = False):
    serving = _replayed(motion, rotations, sinks=[RecorderConfig(str(tmp_path), export_gltf=export_gltf)])
    assert serving.monitor.counts.frames == motion.n_frames and serving.monitor.counts.decode_errors == 0
    return read_bvh(tmp_path / "take.bvh")


@pytest.mark.parametrize("clip", [DEMO_CLIP, CMU_AMC], ids=["bvh", "asf-amc"])
def test_a_take_with_rotations_is_a_rotation_bvh_that_reads_back_as_its_source(clip, tmp_path):
    source = load_motion(clip)
    take = _record(source, tmp_path, rotations=True)
    s, t = source.skeleton, take.skeleton
    assert t.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert all(c == ("Zrotation", "Xrotation", "Yrotation") for j, c in enumerate(t.channels[1:], 1) if c)
    # every source joint in order, by name (BVH names no end site; a leaf that is not one gets one)
    named = [j for j in range(s.n_joints) if not s.end_site[j]]
    assert [t.names[j] for j in named] == [s.names[j].replace(" ", "_") for j in named]
    assert t.end_site[: s.n_joints].tolist() == s.end_site.tolist()
    np.testing.assert_array_equal(t.parents[: s.n_joints], s.parents)
    assert take.n_frames == source.n_frames
    height = source.height
    dp = np.abs(take.positions[:, : s.n_joints] - source.positions).max()
    assert dp <= 1e-5 * height, dp  # float32 rotations and six-decimal angles
    moving = ~s.end_site  # an end site's rotation moves nothing and is not written
    dots = np.abs(np.einsum("tjc,tjc->tj", take.rotations[:, : s.n_joints][:, moving], source.rotations[:, moving]))
    assert dots.min() >= 1 - 1e-6, dots.min()  # the same local rotations, up to a quaternion's sign


def test_a_position_only_stream_records_as_positions(tmp_path):
    source = load_motion(DEMO_CLIP)
    take = _record(source, tmp_path, rotations=False)
    assert all(c == ("Xposition", "Yposition", "Zposition") for c in take.skeleton.channels if c)
    names = [take.skeleton.index(n.replace(" ", "_")) for n in source.skeleton.names]
    assert np.abs(take.positions[:, names] - source.positions).max() <= 1e-4 * source.height


def test_a_rotation_takes_gltf_has_rotation_channels_and_its_keys(tmp_path):
    source = load_motion(DEMO_CLIP)
    take = _record(source, tmp_path, rotations=True, export_gltf=True)
    from replay.formats.gltf import write_gltf

    def channels(path):
        blob = path.read_bytes()
        (length,) = struct.unpack_from("<I", blob, 12)
        doc = json.loads(blob[20 : 20 + length])
        return doc, [
            (doc["nodes"][c["target"]["node"]]["name"], c["target"]["path"]) for c in doc["animations"][0]["channels"]
        ]

    doc, paths = channels(tmp_path / "take.glb")
    write_gltf(tmp_path / "source.glb", source, np.arange(0, source.n_frames, 20))
    assert paths == channels(tmp_path / "source.glb")[1]  # as kfm export of the source: rotations, the root moving
    assert [p for _, p in paths].count("translation") == 1 and take.skeleton.n_joints > 30
    keys = [json.loads(line)["seq"] for line in (tmp_path / "take.keys.jsonl").read_text().splitlines()]
    times = doc["accessors"][doc["animations"][0]["samplers"][0]["input"]]
    assert times["count"] == len(set(keys)) and len(keys) > 5


def _take_with_gltf(clip, tmp_path):
    source = load_motion(clip)
    take = _record(source, tmp_path, rotations=True, export_gltf=True)
    keys = sorted({json.loads(line)["seq"] for line in (tmp_path / "take.keys.jsonl").read_text().splitlines()})
    return source, take, np.array(keys)


@needs_blender
@pytest.mark.slow
@pytest.mark.parametrize("clip", [DEMO_CLIP, CMU_AMC], ids=["bvh", "asf-amc"])
def test_blenders_importers_read_a_take_as_its_source(clip, tmp_path):
    source, take, keys = _take_with_gltf(clip, tmp_path)
    s = source.skeleton
    # the BVH importer (bpy.ops.import_anim.bvh): every joint's world position at every frame
    r = subprocess.run(
        [str(BLENDER_PYTHON), str(Path(__file__).with_name("blender_bvh_check.py")), str(tmp_path / "take.bvh")]
        + [str(source.n_frames)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    heads, tails, names = np.array(seen["heads"]), np.array(seen["tails"]), seen["names"]
    played = np.stack(
        [
            tails[:, names.index(s.names[s.parents[j]])] if s.end_site[j] else heads[:, names.index(s.names[j])]
            for j in range(s.n_joints)
        ],
        axis=1,
    )  # an end site is its bone's tail
    assert np.abs(played - source.positions).max() <= 1e-3 * source.height
    # the glTF importer: the take's .glb keyed at exactly the keyframes the monitor emitted
    gl = blender(tmp_path / "take.glb", source.fps, 2)
    expected = np.round(keys / source.fps * gl["scene_fps"], 6)
    animated = [n for n in s.names if n in gl["keys"]]
    assert len(animated) == int((~s.end_site).sum())
    for name in animated:
        np.testing.assert_allclose(gl["keys"][name], expected, atol=1e-4)


@needs_validator
def test_the_khronos_validator_passes_a_takes_gltf(tmp_path):
    _take_with_gltf(DEMO_CLIP, tmp_path)
    r = subprocess.run(
        ["node", str(VALIDATOR), str(tmp_path / "take.glb")], capture_output=True, text=True, timeout=120
    )
    (report,) = [json.loads(line) for line in r.stdout.splitlines()]
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report


def _events(motion, rotations: bool) -> list:
    events: list = []
    _replayed(motion, rotations, config=ProcessorConfig(candidates=CandidateConfig()), also=events.extend)
    return events


def test_key_and_candidate_events_carry_the_key_frames_rotations_when_the_stream_does():
    from stream.live.events import CandidateEvent, KeyframeEvent

    m = load_motion(DEMO_CLIP)
    with_q, without = _events(m, rotations=True), _events(m, rotations=False)
    posed = [e for e in with_q if isinstance(e, (KeyframeEvent, CandidateEvent))]
    assert sum(isinstance(e, KeyframeEvent) for e in posed) >= 5 and any(isinstance(e, CandidateEvent) for e in posed)
    for e in posed:  # the source's local rotations at the key frame, as sent (float32), to 6 decimals
        np.testing.assert_allclose(np.array(e.pose_rotations), m.rotations[e.seq], atol=1.5e-6)
        doc = e.to_json()
        assert list(doc)[-1] == "pose_rotations" and len(doc["pose_rotations"]) == m.skeleton.n_joints
    key = next(e for e in posed if isinstance(e, KeyframeEvent))
    assert KeyframeEvent.from_json(key.to_json()) == key  # read back by a subscriber
    # without rotations the events are as before: no such key, and the same keys otherwise
    assert all("pose_rotations" not in e.to_json() for e in without)
    skip = ("latency_ms", "instance", "pose_rotations")  # each replay is its own instance
    strip = lambda es: [{k: v for k, v in e.to_json().items() if k not in skip} for e in es]  # noqa: E731
    assert strip(with_q) == strip(without)


def test_a_keyframe_events_rotations_are_checked_when_read():
    from stream.live.events import KeyframeEvent

    doc = {
        "stream": "s", "instance": 0, "seq": 3, "time": 0.025, "cluster": 1, "score": None, "segment_start": 0,
        "segment_end": 3, "latency_frames": 2, "latency_ms": 1.0, "pose": [[0, 1, 2], [3, 4, 5]],
    }  # fmt: skip
    assert KeyframeEvent.from_json(doc).pose_rotations is None
    good = KeyframeEvent.from_json(doc | {"pose_rotations": [[0, 0, 0, 1], [0.6, 0, 0, 0.8]]})
    assert good.pose_rotations == ((0.0, 0.0, 0.0, 1.0), (0.6, 0.0, 0.0, 0.8))
    assert good.to_json()["pose_rotations"] == [[0.0, 0.0, 0.0, 1.0], [0.6, 0.0, 0.0, 0.8]]
    for bad in ([[0, 0, 0, 1]], [[0, 0, 1], [0, 0, 1]], [[0, 0, 0, "1"], [0, 0, 0, 1]], "q"):
        with pytest.raises(ValueError, match="pose_rotations must be a list of \\[x, y, z, w\\] rows, one per joint"):
            KeyframeEvent.from_json(doc | {"pose_rotations": bad})


def test_osc_frames_with_rotations_golden_bytes_and_counts():
    from replay.wire import SkeletonAssembler, osc

    dgram = wire.frame_osc("walk", 7, 12, 120.0, 99, POS, ROT)
    # the last argument: a blob of 32 bytes (big-endian size, as OSC has it), the float32 rotations
    assert b",sifbiib\0" in dgram and dgram.endswith(
        struct.pack(">i", 32) + struct.pack("<8f", 0, 0, 0, 1, 0.6, 0, 0, 0.8)
    )
    msg = wire.decode_osc(dgram, SkeletonAssembler())
    np.testing.assert_array_equal(msg.rotations, ROT.astype(np.float32))
    assert wire.decode_osc(wire.frame_osc("walk", 7, 12, 120.0, 99, POS), SkeletonAssembler()).rotations is None
    # a batch of small frames: one /mocap/frames with the rotations' blob after the count
    dgrams = wire.frames_osc("walk", 7, 12, 120.0, 99, np.stack([POS] * 5), np.stack([ROT] * 5))
    assert len(dgrams) == 1 and b",sifbiiib\0" in dgrams[0] and osc.frames_in(dgrams[0]) == 5
    batch = wire.decode_osc(dgrams[0], SkeletonAssembler())
    assert isinstance(batch, FramesMessage) and batch.rotations.shape == (5, 2, 4) and batch.seq == 12
    # 31 joints with rotations: one frame per datagram, each within the safe size
    m = load_motion(DEMO_CLIP)
    each = wire.frames_osc("walk", 7, 0, m.fps, 99, m.positions[:4], m.rotations[:4])
    assert len(each) == 4 and all(len(d) <= wire.OSC_SAFE_DATAGRAM and osc.frames_in(d) == 1 for d in each)
    # over 50 joints a frame with rotations does not fit (without them it does)
    many = np.zeros((60, 3))
    wire.frame_osc("walk", 7, 0, 120.0, 99, many)
    with pytest.raises(ValueError, match="a frame of 60 joints with rotations takes 1740 bytes, over 1472"):
        wire.frame_osc("walk", 7, 0, 120.0, 99, many, np.tile([0.0, 0, 0, 1], (60, 1)))


def test_osc_rotations_are_checked():
    from replay.wire import SkeletonAssembler

    bad = ROT.copy()
    bad[1] = [0.6, 0.0, 0.0, 0.9]
    with pytest.raises(ProtocolError, match=r"rotations: joint 1 is not a unit quaternion \(length 1.082\)"):
        wire.decode_osc(wire.frame_osc("walk", 7, 12, 120.0, 99, POS, bad), SkeletonAssembler())
    with pytest.raises(ProtocolError, match="rotations of 16 bytes, expected 32 for 1 x 2 joints"):
        wire.decode_osc(wire.frame_osc("walk", 7, 12, 120.0, 99, POS, ROT[:1]), SkeletonAssembler())


def test_a_take_over_osc_with_rotations_is_a_rotation_bvh_of_its_source(tmp_path):
    from replay.playback import OscSender
    from stream.sources import OscConfig

    source = load_motion(DEMO_CLIP)
    serving = ServingThread(
        sources=[OscConfig(0)],
        sinks=[RecorderConfig(str(tmp_path))],
        loop=LoopConfig(until_end=True, stats_every=0),
    )
    bound = serving.start(TIMEOUT)
    sender = OscSender("127.0.0.1", int(bound["osc_port"]))
    Replayer(source, sender, stream="take", speed=4.0, rotations=True).run()  # paced: UDP has no back-pressure
    sender.close()
    assert serving.join(TIMEOUT), "the monitor did not see the end"
    serving.stop()
    counts = serving.monitor.counts
    assert counts.frames == source.n_frames and counts.decode_errors == 0
    take = read_bvh(tmp_path / "take.bvh")
    assert take.skeleton.channels[1] == ("Zrotation", "Xrotation", "Yrotation")  # a rotation BVH
    s = source.skeleton
    assert np.abs(take.positions[:, : s.n_joints] - source.positions).max() <= 1e-5 * source.height
    moving = ~s.end_site
    dots = np.abs(np.einsum("tjc,tjc->tj", take.rotations[:, : s.n_joints][:, moving], source.rotations[:, moving]))
    assert dots.min() >= 1 - 1e-6


def test_forward_positions_by_matrices_equal_forward_kinematics():
    """The live path's forward kinematics (rotation matrices, a level at a time) gives the positions
    the component-major one does, for any tree and any number of frames."""
    from replay.kinematics import depth_levels, forward_kinematics, forward_positions, quat_matrices

    rng = np.random.default_rng(3)
    for n, j in ((1, 1), (1, 59), (3, 21), (40, 31)):
        parents = np.array([-1] + [int(rng.integers(0, k)) for k in range(1, j)])
        t = rng.normal(size=(n, j, 3))
        q = rng.normal(size=(n, j, 4))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        expected, _ = forward_kinematics(parents, t, q)
        np.testing.assert_allclose(forward_positions(parents, depth_levels(parents), t, q), expected, atol=1e-12)
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(
        quat_matrices(q), Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3)), atol=1e-12
    )
