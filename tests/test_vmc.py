"""VMC in and out: the humanoid mapping, the handedness, the strict packet parser, the sans-IO receiver,
and real packets on loopback, decoded by an independent implementation (vmcp, on osc4py3) and sent by it."""

from __future__ import annotations

import json
import re
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CMU_AMC, DATA, HAVE_SHARED
from piped import PipeLines

from replay import load_motion
from replay.bonemap import bone_map, load_bone_map
from replay.data import DEMO_CLIP
from replay.humanoid import HUMAN_BONES, human_parent, humanoid_transforms
from replay.kinematics import forward_kinematics
from replay.playback import Replayer, VmcSender
from replay.skeleton import Motion, Skeleton
from replay.wire import FrameMessage, ProtocolError, SkeletonMessage
from replay.wire.osc import read_packet
from replay.wire.vmc import VmcDecoder, common_rate, frame_bundle, unity_to_right_handed, vmc_message
from stream import KeyframeProcessor
from stream.loop import LoopConfig, ServingThread
from stream.sources import VmcConfig

KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or "kfm"
TIMEOUT = 60.0
SHARED_BVH = sorted((DATA / "bvh").glob("*.bvh")) if HAVE_SHARED else []


@pytest.fixture(scope="module")
def walk() -> Motion:
    return load_motion(DEMO_CLIP)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def humanoid(motion: Motion) -> tuple[tuple[str, ...], np.ndarray]:
    """What a VMC receiver should rebuild: the mapped bones and their world positions (T, B, 3) in metres."""
    pairs = bone_map(motion.skeleton.names, motion.skeleton.parents)
    return tuple(b for b, _ in pairs), motion.positions[:, [j for _, j in pairs]] * motion.metres_per_unit


# -- the mapping -------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", [DEMO_CLIP, CMU_AMC, *SHARED_BVH], ids=lambda p: Path(p).name)
def test_every_common_skeleton_maps_its_limbs_and_trunk(path):
    m = load_motion(path)
    bones = dict(bone_map(m.skeleton.names, m.skeleton.parents))
    core = {"Hips", "Spine", "Chest", "Neck", "Head"}
    for side in ("Left", "Right"):
        core |= {f"{side}{b}" for b in ("UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot")}
    assert core <= set(bones), sorted(core - set(bones))
    assert len(set(bones.values())) == len(bones)  # a joint stands for one bone
    # anatomy, by distances in the rest pose: the head beyond the chest, each hand and foot on its own side
    identity = np.tile([0.0, 0, 0, 1], (1, m.skeleton.n_joints, 1))
    rest = forward_kinematics(m.skeleton.parents, m.skeleton.offsets[None], identity)[0][0]
    at = {b: rest[j] for b, j in bones.items()}
    assert np.linalg.norm(at["Head"] - at["Hips"]) > np.linalg.norm(at["Chest"] - at["Hips"])
    for side, other in (("Left", "Right"), ("Right", "Left")):
        for end, base in (("Hand", "UpperArm"), ("Foot", "UpperLeg")):
            near = np.linalg.norm(at[side + end] - at[side + base])
            assert near < np.linalg.norm(at[side + end] - at[other + base]), (side, end)


def test_a_bone_map_file_names_joints_and_its_errors_name_the_file(walk, tmp_path):
    good = tmp_path / "map.json"
    good.write_text(json.dumps({"lowerneck": "Neck"}))
    assert load_bone_map(good) == {"lowerneck": "Neck"}
    names = tuple("body_origin" if n == "root" else n for n in walk.skeleton.names)
    assert dict(bone_map(names, walk.skeleton.parents))["Hips"] == 0  # the hierarchy's pass finds it
    with pytest.raises(ValueError, match="no joint stands for the hips among a, b, c"):
        bone_map(("a", "b", "c"), np.array([-1, 0, 1]))  # neither the names nor the hierarchy say a body
    assert dict(bone_map(("a", "b", "c"), np.array([-1, 0, 1]), {"b": "Hips"}))["Hips"] == 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"root": "Pelvis"}))
    with pytest.raises(Exception, match="bad.json.*'Pelvis' is not a HumanBodyBones name"):
        load_bone_map(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(Exception, match="expected a JSON object"):
        load_bone_map(bad)
    # a bone whose joint does not descend from its parent bone's is refused, naming both
    crossed = {"lhumerus": "RightUpperArm", "rhumerus": "LeftUpperArm"}
    with pytest.raises(
        ValueError, match="LeftUpperArm is joint 'rhumerus', which does not descend from LeftShoulder's 'lclavicle'"
    ):
        bone_map(walk.skeleton.names, walk.skeleton.parents, crossed)


def test_the_humanoid_tree_hangs_a_bone_on_its_nearest_present_ancestor():
    assert human_parent("Neck", set(HUMAN_BONES)) == "UpperChest"
    assert human_parent("Neck", {"Hips", "Spine", "Chest", "Neck"}) == "Chest"
    assert human_parent("LeftUpperArm", {"Hips", "Spine", "LeftUpperArm"}) == "Spine"
    assert human_parent("Hips", set(HUMAN_BONES)) is None
    assert len(HUMAN_BONES) == 55
    assert all(HUMAN_BONES.index(human_parent(b, set(HUMAN_BONES))) < HUMAN_BONES.index(b) for b in HUMAN_BONES[1:])


def test_local_transforms_rebuild_the_mapped_joints_exactly_and_mirroring_is_its_own_inverse(walk):
    pairs = bone_map(walk.skeleton.names, walk.skeleton.parents)
    bones, expected = humanoid(walk)
    pos, rot = humanoid_transforms(walk, pairs)
    parents = np.array([-1] + [bones.index(human_parent(b, set(bones))) for b in bones[1:]])
    world, _ = forward_kinematics(parents, pos, rot)
    np.testing.assert_allclose(world, expected, atol=1e-9)  # joints between mapped ones fold in exactly
    p2, q2 = unity_to_right_handed(*unity_to_right_handed(pos, rot))
    assert np.array_equal(p2, pos) and np.array_equal(q2, rot)
    # at the rest pose every local rotation is the identity: rotations are relative to it
    rest = Motion(
        walk.skeleton,
        walk.positions[:1],
        np.tile([0.0, 0, 0, 1], (1, walk.skeleton.n_joints, 1)),
        np.broadcast_to(walk.skeleton.offsets, (1, walk.skeleton.n_joints, 3)).copy(),
        fps=walk.fps,
        unit=walk.unit,
        metres_per_unit=walk.metres_per_unit,
    )
    _, rest_rot = humanoid_transforms(rest, pairs)
    np.testing.assert_allclose(rest_rot, np.tile([0.0, 0, 0, 1], (1, len(pairs), 1)), atol=1e-12)


# -- the packet parser ---------------------------------------------------------------------------------


def test_a_frame_bundle_parses_back_to_what_was_put_in(walk):
    sender = VmcSender(walk, "127.0.0.1", 9)
    try:
        packet = frame_bundle(sender.bones, sender.positions[10], sender.rotations[10], 10 / 120)
    finally:
        sender.close()
    messages = [vmc_message(a, args) for a, args in read_packet(packet)]
    kinds = [m[0] for m in messages]
    assert kinds == ["root"] + ["bone"] * len(sender.bones) + ["ok", "time"]
    got = {m[1]: unity_to_right_handed(np.array(m[2][:3]), np.array(m[2][3:])) for m in messages if m[0] == "bone"}
    assert list(got) == list(sender.bones)
    for k, b in enumerate(sender.bones):
        np.testing.assert_allclose(got[b][0], sender.positions[10, k], atol=1e-6)  # float32 on the wire
        np.testing.assert_allclose(got[b][1], sender.rotations[10, k], atol=1e-6)
    assert messages[-1] == ("time", pytest.approx(10 / 120))


def _osc(address: str, tags: str, *args) -> bytes:
    def s(text: str) -> bytes:
        raw = text.encode() + b"\0"
        return raw + b"\0" * (-len(raw) % 4)

    body = b""
    for tag, v in zip(tags[1:], args):
        body += s(v) if tag == "s" else struct.pack(">f" if tag == "f" else ">i", v)
    return s(address) + s(tags) + body


def _bundle(*elements: bytes) -> bytes:
    return b"#bundle\0" + struct.pack(">Q", 1) + b"".join(struct.pack(">i", len(e)) + e for e in elements)


BONE = ("/VMC/Ext/Bone/Pos", ",sfffffff", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    "packet, reason",
    [
        (b"", "without its NUL"),
        (b"VMC/Ext/OK\0\0", "not an OSC message: address"),
        (_osc("/VMC/Ext/Bone/Pos", ",sfff", "Hips", 0.0, 1.0, 0.0), "expected a bone name and 7 numbers"),
        (
            _osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Tail", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            "'Tail' is not a HumanBodyBones",
        ),
        (_osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Hips", float("nan"), 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), "finite"),
        (_osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), "not a unit quaternion"),
        (_osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Hips", 0.0, 1e10, 0.0, 0.0, 0.0, 0.0, 1.0), "within"),
        (_osc(*BONE)[:-6], "arguments end early"),
        (_osc("/VMC/Ext/Bone/Pos", ",sfffffffh", *BONE[2:], 0), "unsupported OSC type tag 'h'"),
        (_osc("/VMC/Ext/Bone/Pos", ",sfffffffb", *BONE[2:], 400), "a blob of 400 bytes does not fit"),
        (_osc("/VMC/Ext/Bone/Pos", ",sfffffffb", *BONE[2:], 0), "got 9 arguments"),
        (_osc("/VMC/Ext/T", ",s", "soon"), "expected one finite float"),
        (_osc("/mocap/frame", ",s", "walk"), "not a VMC message"),
        (b"#bundle\0" + b"\0" * 8 + struct.pack(">i", 4000) + _osc(*BONE), "does not fit the packet"),
        (b"#bundle\0" + b"\0" * 8 + struct.pack(">i", -4), "does not fit the packet"),
        (_bundle(_bundle(_bundle(_bundle(_bundle(_osc(*BONE)))))), "nested deeper than 4"),
        (_bundle(*[_osc("/VMC/Ext/OK", ",i", 1)] * 1025), "more than 1024 elements"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_every_malformed_packet_is_one_protocol_error(packet, reason):
    with pytest.raises(ProtocolError, match=reason) as e:
        for address, args in read_packet(packet):
            vmc_message(address, args)
    assert "\n" not in str(e.value)


# -- the sans-IO receiver ----------------------------------------------------------------------------


def _feed(receiver: VmcDecoder, packets, sender=("127.0.0.1", 5555), t0=0.0, dt=1 / 120):
    for k, p in enumerate(packets):
        receiver.datagram(p, sender, t0 + k * dt)
    return receiver.messages()


def test_the_receiver_rebuilds_the_skeleton_and_positions_and_states_the_rate(walk):
    sender = VmcSender(walk, "127.0.0.1", 9)
    sender.close()
    bones, expected = humanoid(walk)
    notes: list[str] = []
    receiver = VmcDecoder(warn=notes.append)
    packets = [frame_bundle(sender.bones, sender.positions[i], sender.rotations[i], i / walk.fps) for i in range(200)]
    # arrival jitters; the sender's own /VMC/Ext/T times give the rate
    rng = np.random.default_rng(0)
    out = []
    for i, p in enumerate(packets):
        receiver.datagram(p, ("127.0.0.1", 5555), i / 120 + rng.uniform(0, 0.004))
        out += receiver.messages()
    skel = [m for m, _ in out if isinstance(m, SkeletonMessage)]
    frames = [m for m, _ in out if isinstance(m, FrameMessage)]
    assert len(skel) == 1 and skel[0].fps == 120.0 and skel[0].stream == "vmc-127.0.0.1"  # the host: stable
    assert skel[0].skeleton.names == bones and skel[0].metres_per_unit == 1.0
    assert [f.seq for f in frames] == list(range(200))
    np.testing.assert_allclose(np.stack([f.positions for f in frames]), expected[:200], atol=2e-6)
    assert any("120.00 fps by its /VMC/Ext/T times, taken as 120" in n for n in notes), notes
    ended = receiver.tick(1e6)  # silence: the stream ends after its last frame
    assert [type(m).__name__ for m, _ in ended] == ["EndMessage"] and receiver.messages() == []


def test_without_bundles_a_frame_ends_at_its_marker_and_missing_bones_keep_their_last_value():
    receiver = VmcDecoder(stream="solo", fps=60.0)
    hips = lambda y: _osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Hips", 0.0, y, 0.0, 0.0, 0.0, 0.0, 1.0)  # noqa: E731
    spine = _osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Spine", 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0)
    ok = _osc("/VMC/Ext/OK", ",i", 1)
    out = _feed(receiver, [hips(1.0), spine, ok, hips(1.5), ok, ok])  # the second OK moved nothing: no frame
    frames = [m for m, _ in out if isinstance(m, FrameMessage)]
    assert len(frames) == 2 and out[0][0].stream == "solo"
    np.testing.assert_allclose(frames[1].positions, [[0, 1.5, 0], [0, 1.6, 0]], atol=1e-6)  # spine kept its 0.1
    # a new bone: a new skeleton, said once
    head = _osc("/VMC/Ext/Bone/Pos", ",sfffffff", "Head", 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 1.0)
    out = _feed(receiver, [head, ok])
    assert isinstance(out[0][0], SkeletonMessage) and out[0][0].skeleton.names == ("Hips", "Spine", "Head")
    assert out[0][0].skeleton_id != frames[0].skeleton_id and isinstance(out[1][0], FrameMessage)


def test_bones_without_hips_are_refused_and_a_second_sender_gets_its_own_stream():
    receiver = VmcDecoder(stream="a", fps=30.0)
    arm = _osc("/VMC/Ext/Bone/Pos", ",sfffffff", "LeftHand", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ProtocolError, match="without the Hips"):
        receiver.datagram(_bundle(arm), ("127.0.0.1", 1), 0.0)
    receiver.datagram(_bundle(_osc(*BONE)), ("127.0.0.1", 2), 0.0)
    receiver.datagram(_bundle(_osc(*BONE)), ("127.0.0.1", 3), 0.0)
    streams = [m.stream for m, _ in receiver.messages() if isinstance(m, SkeletonMessage)]
    assert streams == ["a", "a-3"]  # the same bones from the same host at once: the second by its port


def test_common_rates():
    assert common_rate(59.4) == 60.0 and common_rate(119.0) == 120.0 and common_rate(29.7) == 30.0
    assert common_rate(75.0) == 75.0 and common_rate(1e9) == 10_000.0


# -- real packets on loopback -------------------------------------------------------------------------


def _monitor_vmc(**cfg) -> tuple[ServingThread, list]:
    events: list = []
    notes: list[str] = []
    loop = LoopConfig(until_end=True, stats_every=0)
    serving = ServingThread(sources=[VmcConfig(0, **cfg)], loop=loop, also=events.extend, log=notes.append)
    serving.start(TIMEOUT)
    serving.notes = notes  # type: ignore[attr-defined]
    return serving, events


def _strip(events) -> list[dict]:
    """What must be equal: every field but the stream's name and instance, the pose (float32) and
    the score (a cosine of float32 differences), which are compared to their precision, and the key's
    rotations, which only the live stream carries."""
    skip = ("latency_ms", "stream", "instance", "pose", "score", "pose_rotations")
    return [{k: v for k, v in e.to_json().items() if k not in skip} for e in events]


def test_replay_to_monitor_over_vmc_gives_the_keyframes_of_the_same_humanoid_clip(walk):
    serving, events = _monitor_vmc()
    port = serving.bound["vmc_port"]
    sender = VmcSender(walk, "127.0.0.1", port)
    Replayer(walk, sender, stream="walk", speed=4.0).run()  # paced: a burst could outrun the socket buffer
    sender.close()
    assert serving.join(TIMEOUT), "the monitor did not see the stream end"
    serving.stop()
    counts = serving.monitor.counts
    assert counts.frames == walk.n_frames and counts.gaps == 0 and counts.decode_errors == 0
    # the same clip as the receiver rebuilds it (its bones, offsets, metres), through the same processor
    bones, positions = humanoid(walk)
    first = [m for m in serving.monitor.streams.values()][0].processor.skeleton
    assert first.names == bones
    skeleton = Skeleton(bones, first.parents, first.offsets, first.channels, first.end_site)
    direct = KeyframeProcessor(skeleton, 120.0, "walk")
    expected = direct.learn_many(positions.astype(np.float32)) + direct.flush()
    assert len(expected) >= 5 and _strip(events) == _strip(expected)  # the same keys, clusters, segments
    # VMC carries the bones' rotations, and so do the key events: one unit quaternion per joint
    for e in events:
        q = np.array(e.pose_rotations)
        assert q.shape == (len(bones), 4) and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    score = lambda es: np.array([np.nan if e.score is None else e.score for e in es])  # noqa: E731
    # the score is a cosine between differences of frames 1/120 s apart, which float32 rounding of the
    # local transforms moves a little (measured: at most 0.005 on this clip)
    np.testing.assert_allclose(score(events), score(expected), atol=0.01)
    # the poses agree to float32 precision after the handedness round trip (metres)
    np.testing.assert_allclose(np.array([e.pose for e in events]), np.array([e.pose for e in expected]), atol=2e-4)


PEER = [sys.executable, str(Path(__file__).with_name("vmcp_peer.py"))]
needs_vmcp = pytest.mark.skipif(
    subprocess.run([sys.executable, "-c", "import vmcp, osc4py3"], capture_output=True).returncode != 0,
    reason="vmcp[osc4py3], the independent VMC peer, is in the test extra",
)


@needs_vmcp
def test_vmcp_decodes_every_bone_of_every_frame_kfm_replay_sends(walk):
    port = free_udp_port()
    sender = VmcSender(walk, "127.0.0.1", 9)
    sender.close()
    total = len(sender.bones) * walk.n_frames
    peer = subprocess.Popen([*PEER, "receive", str(port), str(total), "60"], stdout=subprocess.PIPE, text=True)
    said = PipeLines(peer.stdout)
    try:
        said.line_with("ready", TIMEOUT)
        r = subprocess.run(
            [KFM, "replay", str(DEMO_CLIP), "--vmc", f"127.0.0.1:{port}", "--speed", "4", "--wait", "0"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
        assert r.returncode == 0, r.stderr
        peer.wait(TIMEOUT)
    finally:
        peer.kill()
    head, _, out = said.rest(TIMEOUT).partition("\n")
    assert head == "ready", head  # its first line
    got = json.loads(out)
    assert list(got) == list(sender.bones)
    for k, bone in enumerate(sender.bones):
        sent_p, sent_q = unity_to_right_handed(sender.positions[:, k], sender.rotations[:, k])
        values = np.array(got[bone], dtype=float)
        assert len(values) == walk.n_frames, bone  # every frame
        np.testing.assert_allclose(values[:, :3], sent_p, atol=1e-6)  # float32 on the wire
        np.testing.assert_allclose(values[:, 3:], sent_q, atol=1e-6)


@needs_vmcp
def test_vmcp_driving_kfm_monitor_gives_keyframe_events(walk, tmp_path):
    serving, events = _monitor_vmc(stream="vmcp", fps=120.0)
    sender = VmcSender(walk, "127.0.0.1", 9)
    sender.close()
    pos, rot = unity_to_right_handed(sender.positions, sender.rotations)  # what a Unity app would send
    frames = tmp_path / "frames.npz"
    np.savez(frames, bones=np.array(sender.bones), positions=pos, rotations=rot)
    r = subprocess.run([*PEER, "send", str(serving.bound["vmc_port"]), str(frames), "240"], timeout=TIMEOUT)
    assert r.returncode == 0
    assert serving.join(TIMEOUT), "the monitor did not see the stream end"
    serving.stop()
    c = serving.monitor.counts
    assert c.decode_errors == 0 and c.frames == walk.n_frames and c.ended == 1
    assert len(events) >= 5 and {e.stream for e in events} == {"vmcp"}
    assert any("VMC from" in n and "stream 'vmcp'" in n for n in serving.notes)  # type: ignore[attr-defined]


@needs_vmcp
def test_a_vmcp_rotation_stream_records_as_a_rotation_bvh_of_what_it_sent(walk, tmp_path):
    from stream.sinks import RecorderConfig

    loop = LoopConfig(until_end=True, stats_every=0)
    serving = ServingThread(
        sources=[VmcConfig(0, stream="vmcp", fps=120.0)], sinks=[RecorderConfig(str(tmp_path))], loop=loop
    )
    bound = serving.start(TIMEOUT)
    sender = VmcSender(walk, "127.0.0.1", 9)
    sender.close()
    pos, rot = unity_to_right_handed(sender.positions, sender.rotations)  # what a Unity app would send
    frames = tmp_path / "frames.npz"
    np.savez(frames, bones=np.array(sender.bones), positions=pos, rotations=rot)
    r = subprocess.run([*PEER, "send", str(bound["vmc_port"]), str(frames), "240"], timeout=TIMEOUT)
    assert r.returncode == 0
    assert serving.join(TIMEOUT), "the monitor did not see the stream end"
    serving.stop()
    assert serving.monitor.counts.frames == walk.n_frames and serving.monitor.counts.decode_errors == 0
    take = load_motion(tmp_path / "vmcp.bvh")
    bones, expected = humanoid(walk)
    index = [take.skeleton.index(b) for b in bones]
    assert all("Zrotation" in take.skeleton.channels[j] for j in index)  # a rig: rotations on every bone
    np.testing.assert_allclose(take.positions[:, index], expected, atol=1e-5)  # metres, as sent (float32)
    # every bone below the hips turns as the sender said: its local rotation, mirrored back from Unity's
    # axes (to float32)
    dots = np.abs(np.einsum("tbc,tbc->tb", take.rotations[:, index[1:]], sender.rotations[:, 1:]))
    assert dots.min() >= 1 - 1e-5


def test_the_cli_sends_vmc_and_the_monitor_takes_it(tmp_path):
    port = free_udp_port()
    monitor = subprocess.Popen(
        [
            KFM,
            "monitor",
            "--vmc",
            str(port),
            "--events",
            "",
            "--until-end",
            "--print-events",
            "--stats-every",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    printed, said = PipeLines(monitor.stdout), PipeLines(monitor.stderr)  # nothing read ahead lost
    try:
        line = said.line_with("listening", TIMEOUT)
        assert f"vmc udp://127.0.0.1:{port}" in line, line
        r = subprocess.run(
            [KFM, "replay", str(DEMO_CLIP), "--vmc", f"127.0.0.1:{port}", "--speed", "4"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
        assert r.returncode == 0 and "as VMC, " in r.stderr, r.stderr
        monitor.wait(TIMEOUT)
        out, err = printed.rest(TIMEOUT), said.rest(TIMEOUT)
    finally:
        monitor.kill()
        monitor.wait(TIMEOUT)
    events = [json.loads(x) for x in out.splitlines()]
    assert len(events) >= 5 and all(e["stream"] == "vmc-127.0.0.1" for e in events)
    assert "frames 471" in err and "taken as 120" in err, err
    assert re.search(r"VMC from 127\.0\.0\.1:\d+: stream 'vmc-127\.0\.0\.1'", err), err  # host:port, not a tuple


def test_a_restarted_sender_keeps_its_stream_name_and_another_bone_set_gets_its_own():
    sender = VmcSender(load_motion(DEMO_CLIP), "127.0.0.1", 9)  # never sends: builds the packets
    sender.close()
    receiver = VmcDecoder(fps=120.0)
    names = []
    for port, bones in ((5555, sender.bones), (6666, sender.bones), (7777, sender.bones[:-2])):
        frame = frame_bundle(bones, sender.positions[0][: len(bones)], sender.rotations[0][: len(bones)], 0.0)
        for i in range(40):
            receiver.datagram(frame, ("127.0.0.1", port), i / 120)
        made = receiver.tick(100.0)  # silent: ended, as a sender that was killed; what it made
        names += [m.stream for m, _ in made if isinstance(m, SkeletonMessage)]
    assert names == ["vmc-127.0.0.1", "vmc-127.0.0.1", "vmc-127.0.0.1-2"]


def test_feed_gives_a_datagrams_messages_and_a_malformed_one_as_its_protocol_error():
    decoder = VmcDecoder(stream="a", fps=30.0)
    out = decoder.feed(_bundle(_osc(*BONE)), ("127.0.0.1", 2), 0.5)
    assert [type(m).__name__ for m, _ in out] == ["SkeletonMessage", "FrameMessage"] and {t for _, t in out} == {0.5}
    arm = _osc("/VMC/Ext/Bone/Pos", ",sfffffff", "LeftHand", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    ((error, at),) = decoder.feed(_bundle(arm), ("127.0.0.1", 3), 0.75)
    assert isinstance(error, ProtocolError) and "without the Hips" in str(error) and at == 0.75
    assert decoder.feed(b"not osc", ("127.0.0.1", 2), 1.0)[-1][0].__class__ is ProtocolError
