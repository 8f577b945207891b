"""The studios' systems in: OptiTrack NatNet, Xsens MVN, Rokoko Studio Live, Axis Neuron.

Each decoder is checked against what no one here wrote: NatNet against the ``natnet`` package
(TimSchneider42/python-natnet-client, its own client and its own parser); MVN against datagrams
built field by field from the tables of Xsens' protocol specification; Rokoko against the JSON v3
sample of its "Custom Streaming" article (and LZ4 frames from the lz4 package, as Rokoko's add-on
reads them); Axis Neuron against the header layout of its user manual. Then each sender and
receiver through real sockets on loopback, and the sans-IO receivers' edge cases. Every receive
has a timeout; no sleeps.
"""

from __future__ import annotations

import json
import select
import struct
import threading
import time

import numpy as np
import pytest
from studio_garbage import GARBAGE, SKELETONS, V41, VALID, natnet_frame

from replay import load_motion
from replay.data import DEMO_CLIP
from replay.kinematics import forward_kinematics
from replay.playback.studio import MvnSender, NatNetServer, NeuronSender, RokokoSender
from replay.wire import EndMessage, FrameMessage, ProtocolError, SkeletonMessage, mvn, natnet, neuron, rokoko
from replay.wire.natnet_client import NatNetDecoder
from replay.wire.studio import MvnDecoder, NeuronDecoder, RokokoDecoder
from stream.sources import MvnConfig, NatNetConfig, NeuronConfig, RokokoConfig

TIMEOUT = 30.0
VERSIONS = [(3, 0, 0, 0), (3, 1, 0, 0), (4, 0, 0, 0), (4, 1, 0, 0), (4, 2, 0, 0)]
MOTIVE = ("127.0.0.1", natnet.COMMAND_PORT)  # where a NatNet client's datagrams come from


@pytest.fixture(scope="module")
def walk():
    return load_motion(DEMO_CLIP)


def _split(items):
    frames = [m for m, _ in items if isinstance(m, FrameMessage)]
    skeletons = [m for m, _ in items if isinstance(m, SkeletonMessage)]
    errors = [m for m, _ in items if isinstance(m, ProtocolError)]
    return frames, skeletons, errors


# -- NatNet against the natnet package -----------------------------------------------------------


def _natnet_client(port: int):
    natnet_package = pytest.importorskip("natnet")
    return natnet_package.NatNetClient(
        server_ip_address="127.0.0.1", local_ip_address="127.0.0.1", command_port=port, use_multicast=False
    )


@pytest.mark.parametrize("version", VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_the_natnet_package_reads_the_replay_server_as_it_reads_motive(walk, version, capsys):
    """Its client connects, reads the server info, the data descriptions and the frames (in unicast,
    on its command socket), each with its own parser for that NatNet version."""
    server = NatNetServer(walk, "127.0.0.1", 0, "Walker", version, others=True)
    client = _natnet_client(server.port)
    serving = threading.Thread(target=server.wait_for_subscriber, args=(TIMEOUT,), daemon=True)
    serving.start()
    descriptions, frames = [], []
    client.on_data_description_received_event.handlers.append(descriptions.append)
    client.on_data_frame_received_event.handlers.append(frames.append)
    try:
        client.connect(timeout=TIMEOUT)
        assert tuple(client.server_info.nat_net_protocol_version.components) == version
        client.request_modeldef()
        serving.join(TIMEOUT)
        assert server.described, "the client's request for the descriptions did not come"
        sock = client._NatNetClient__command_socket
        deadline = time.monotonic() + TIMEOUT
        while not descriptions and time.monotonic() < deadline:
            select.select([sock], [], [], 1.0)
            client.update_sync()
        n = 40
        for k in range(n):
            server.frame("walk", 1, k, walk.fps, 0, None)
        while len(frames) < n and time.monotonic() < deadline:
            select.select([sock], [], [], 1.0)
            client.update_sync()
            server.serve()
    finally:
        client.shutdown()
        server.close()
    assert "Warning" not in capsys.readouterr().out  # the package's complaint about a packet's size
    (skeleton,) = descriptions[-1].skeletons
    assert skeleton.name == "Walker" and skeleton.id_num == 1
    body = server.body
    bones = skeleton.rigid_body_descriptions
    assert [b.name for b in bones] == [f"Walker_{b}" for b in body.bones]
    assert [b.parent_id for b in bones] == [int(p) + 1 for p in body.parents]
    np.testing.assert_allclose([b.pos for b in bones], body.local_pos[0], atol=1e-6)
    assert [f.prefix.frame_number for f in frames[:n]] == list(range(n))
    for f in frames[:n]:
        k = f.prefix.frame_number
        assert f.suffix.timestamp == pytest.approx(k / walk.fps)
        (data,) = f.skeletons
        assert [b.id_num & 0xFFFF for b in data.rigid_bodies] == list(range(1, len(body.bones) + 1))
        np.testing.assert_allclose([b.pos for b in data.rigid_bodies], body.local_pos[k], atol=1e-6)
        np.testing.assert_allclose([b.rot for b in data.rigid_bodies], body.local_rot[k], atol=1e-6)
        assert len(f.rigid_bodies) == 1 and len(f.labeled_markers) == 1 and len(f.devices) == 1


@pytest.mark.parametrize("version", VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_the_natnet_decoder_and_the_natnet_package_agree_on_every_section_of_a_frame(version):
    pytest.importorskip("natnet")
    from natnet.data_descriptions import DataDescriptions
    from natnet.data_frame import DataFrame
    from natnet.packet_buffer import PacketBuffer
    from natnet.version import Version

    rng = np.random.default_rng(5)
    p, q = rng.normal(size=(3, 3)), rng.normal(size=(3, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    packet = natnet.encode_frame(77, [(4, (4 << 16) | np.array([1, 2, 3]), p, q)], 12.5, version, others=True)
    kind, payload = natnet.read_packet(packet)
    ours = natnet.decode_frame(payload, version)
    buffer = PacketBuffer(packet)
    buffer.read_uint16(), buffer.read_uint16()
    theirs = DataFrame.read_from_buffer(buffer, Version(*version))
    assert buffer.pointer == len(packet)  # it read every byte, as ours does
    assert (ours.frame, ours.timestamp) == (theirs.prefix.frame_number, theirs.suffix.timestamp) == (77, 12.5)
    (mine,), (its,) = ours.skeletons, theirs.skeletons
    assert mine.id == its.id_num == 4
    np.testing.assert_array_equal(mine.bones["pos"], [b.pos for b in its.rigid_bodies])
    np.testing.assert_array_equal(mine.bones["rot"], [b.rot for b in its.rigid_bodies])
    assert {"rigid bodies", "labeled markers", "force plates", "devices", "marker sets"} <= ours.others
    model = natnet.encode_model(SKELETONS, version)
    buffer = PacketBuffer(model)
    buffer.read_uint16(), buffer.read_uint16()
    its_model = DataDescriptions.read_from_buffer(buffer, Version(*version))
    (mine_d,), _ = natnet.decode_model(natnet.read_packet(model)[1], version)
    assert buffer.pointer == len(model)
    assert [(b.name, b.id_num, b.parent_id) for b in its_model.skeletons[0].rigid_body_descriptions] == [
        (b.name, b.id, b.parent) for b in mine_d.bones
    ]


# -- each system through its sockets --------------------------------------------------------------


def _pump(source, send, n: int, before=None) -> list:
    """Send ``n`` frames (``send(k)``) and read the source until all came (or the timeout)."""
    items: list = []
    for k in range(n):
        send(k)
        ready, _, _ = select.select([source.pollable()], [], [], 0.0)
        if ready:
            items += source.receive(1000)
    deadline = time.monotonic() + TIMEOUT
    while len(_split(items)[0]) < n and time.monotonic() < deadline:
        select.select([source.pollable()], [], [], 1.0)
        items += source.receive(1000)
        items += source.tick(time.perf_counter())
        if before:
            before()
    return items


def _open(kind: str, walk, warned):
    if kind == "natnet":
        server = NatNetServer(walk, "127.0.0.1", 0)
        source = NatNetConfig(command_port=server.port).open(None, warned.append)
        deadline = time.monotonic() + TIMEOUT
        while not server.wait_for_subscriber(0.05):
            assert time.monotonic() < deadline
            source.receive(100)
            source.tick(time.perf_counter())
        return source, server
    config = {"mvn": MvnConfig(0), "rokoko": RokokoConfig(0), "neuron": NeuronConfig(0)}[kind]
    source = config.open(None, warned.append)
    sender = {"mvn": MvnSender, "rokoko": RokokoSender, "neuron": NeuronSender}[kind]
    return source, sender(walk, "127.0.0.1", source.address)


@pytest.mark.parametrize("kind", ["natnet", "mvn", "rokoko", "neuron"])
def test_each_system_sends_the_walk_and_its_source_gives_it_back(kind, walk):
    """Positions within 0.01% of the body's height of the humanoid bones' world positions, local
    rotations whose forward kinematics put every bone where it is, frames numbered from 0."""
    warned: list[str] = []
    source, sender = _open(kind, walk, warned)
    n = 60
    try:
        serve = sender.serve if kind == "natnet" else None
        items = _pump(source, lambda k: sender.frame("walk", 1, k, walk.fps, 0, None), n, serve)
        items += source.tick(time.perf_counter() + 10)  # silent: ended
    finally:
        source.close()
        sender.close()
    frames, skeletons, errors = _split(items)
    assert not errors and len(skeletons) == 1, (errors, warned)
    assert [f.seq for f in frames] == list(range(n))
    assert isinstance(items[-1][0], EndMessage) and items[-1][0].seq == n - 1
    body = sender.body
    sk = skeletons[0]
    names = list(sk.skeleton.names)
    rows = [names.index(b if kind != "natnet" else f"Skeleton_{b}") for b in body.bones]
    got = np.array([f.positions for f in frames])[:, rows]
    height = walk.height * walk.metres_per_unit
    assert np.abs(got - body.world_pos[:n]).max() / height < 1e-4
    # the local rotations, composed down the tree, are the bones' world rotations as sent
    q = np.array([f.rotations for f in frames]).astype(np.float64)
    _, world = forward_kinematics(sk.skeleton.parents, np.zeros(q.shape[:-1] + (3,)), q)
    assert np.abs(np.abs(np.sum(world[:, rows] * body.world_rot[:n], axis=-1)) - 1).max() < 1e-5
    assert sk.rotations and not sk.offsets_fixed


def test_rokoko_reads_the_documented_sample_and_its_lz4_form():
    """The JSON v3 sample of Rokoko's "Custom Streaming" article, written as JSON (its comments and
    ``{r, g, b}`` shorthands filled in), plain and as an LZ4 frame."""
    sample = {
        "version": 3,
        "fps": 60,
        "scene": {
            "timestamp": 0,
            "actors": [
                {
                    "name": "Dimitris",
                    "color": {"r": 255, "g": 0, "b": 0},
                    "meta": {
                        "hasGloves": True,
                        "hasLeftGlove": True,
                        "hasRightGlove": True,
                        "hasBody": True,
                        "hasFace": True,
                    },
                    "dimensions": {"totalHeight": 180, "hipHeight": 100},
                    "body": {
                        "hip": {"position": {"x": 0, "y": 0, "z": 0}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                        "spine": {
                            "position": {"x": 0.1, "y": 0.2, "z": 0.3},
                            "rotation": {"x": 0.5, "y": 0.5, "z": 0.5, "w": 0.5},
                        },
                    },
                    "face": {"leftEyeBlink": 0},
                }
            ],
            "props": [
                {
                    "name": "Box1",
                    "color": {"r": 0, "g": 0, "b": 255},
                    "type": 0,
                    "position": {"x": 0, "y": 0, "z": 0},
                    "rotation": {"x": 0, "y": 0, "z": 0, "w": 1},
                }
            ],
        },
    }
    from lz4 import frame

    raw = json.dumps(sample).encode()
    for data in (raw, frame.compress(raw)):
        scene = rokoko.decode(data)
        assert scene.fps == 60 and scene.timestamp == 0 and scene.props == 1 and scene.compressed == (data != raw)
        (actor,) = scene.actors
        assert actor.name == "Dimitris" and actor.joints == ("hip", "spine") and actor.face
        # Y up, Z forward, left-handed (Unity's) as right-handed: x mirrored, the quaternion's y and z negated
        np.testing.assert_allclose(actor.positions[1], [-0.1, 0.2, 0.3])
        np.testing.assert_allclose(actor.rotations[1], [0.5, -0.5, -0.5, 0.5])
    warned: list[str] = []
    r = RokokoDecoder(warn=warned.append)
    for k in range(3):
        sample["scene"]["timestamp"] = k / 60
        r.datagram(json.dumps(sample).encode(), ("10.0.0.2", 14043), float(k))
    frames, skeletons, errors = _split(r.messages())
    assert len(frames) == 3 and skeletons[0].stream == "Dimitris" and skeletons[0].fps == 60
    assert any("prop" in w for w in warned) and any("face is skipped" in w for w in warned)
    assert sum("prop" in w for w in warned) == 1  # said once


def _mvn_header(kind: int, sample: int, items: int, ms: int, character: int, body: int, props: int, size: int) -> bytes:
    """The spec's "Header" table, field by field (big-endian)."""
    return (
        b"MXTP" + b"%02d" % kind  # ID string, 6 bytes
        + struct.pack(">I", sample)  # sample counter, 4 bytes
        + struct.pack(">B", 0x80)  # datagram counter, 1 byte: the last (and only) one of the sample
        + struct.pack(">B", items)  # number of items, 1 byte
        + struct.pack(">I", ms)  # time code, 4 bytes
        + struct.pack(">B", character)  # character ID, 1 byte
        + struct.pack(">B", body)  # number of body segments, 1 byte
        + struct.pack(">B", props)  # number of props, 1 byte
        + struct.pack(">B", 0)  # number of finger tracking segments, 1 byte
        + b"\0\0"  # reserved, 2 bytes
        + struct.pack(">H", size)  # size of payload, 2 bytes
    )  # fmt: skip


def test_mvn_decodes_datagrams_built_from_the_specification_tables():
    # type 02, per segment: segment ID (4 bytes), x y z (3 x 4 bytes), q1 q2 q3 q4 (4 x 4 bytes), q1 the real part
    items = [
        (1, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),  # Pelvis, a metre up (MVN: Z up)
        (2, (0.0, 0.0, 1.1), (0.70710678, 0.0, 0.0, 0.70710678)),  # L5: 90 degrees about MVN's Z
        (1, (5.0, 5.0, 5.0), (1.0, 0.0, 0.0, 0.0)),  # a prop (after the body segments): skipped
    ]
    payload = b"".join(struct.pack(">i3f4f", i, *p, *q) for i, p, q in items)
    data = _mvn_header(2, 41, 3, 1500, 3, 2, 1, len(payload)) + payload
    d = mvn.decode(data)
    assert (d.kind, d.sample, d.last, d.time, d.character, d.extra) == (2, 41, True, 1.5, 3, 1)
    assert d.ids.tolist() == [1, 2]
    np.testing.assert_allclose(d.positions, [[0.0, 1.0, 0.0], [0.0, 1.1, 0.0]], atol=1e-6)  # Y up here
    np.testing.assert_allclose(d.rotations[1], [0.0, 0.70710678, 0.0, 0.70710678], atol=1e-6)  # about Y, scalar last
    # type 12: text; type 13: the null pose (segment count, then per segment a length-prefixed name and origin)
    meta = b"name:Ann\nxmid:77\n"
    assert mvn.decode(_mvn_header(12, 0, 0, 0, 3, 0, 0, len(meta)) + meta).meta == {"name": "Ann", "xmid": "77"}
    scale = struct.pack(">i", 2) + struct.pack(">i", 6) + b"Pelvis" + struct.pack(">3f", 0, 0, 1)
    scale += struct.pack(">i", 2) + b"L5" + struct.pack(">3f", 0, 0, 1.1) + struct.pack(">i", 0)
    assert mvn.decode(_mvn_header(13, 0, 0, 0, 3, 0, 0, len(scale)) + scale).names == {1: "Pelvis", 2: "L5"}
    # type 03: point ID and x y z
    points = struct.pack(">i3f", 1, 0.0, 0.0, 1.0)
    p = mvn.decode(_mvn_header(3, 42, 1, 1508, 3, 1, 0, len(points)) + points)
    assert p.rotations is None and p.positions.tolist() == [[0.0, 1.0, 0.0]]
    warned: list[str] = []
    r = MvnDecoder(warn=warned.append)
    r.datagram(_mvn_header(12, 0, 0, 0, 3, 0, 0, len(meta)) + meta, ("10.0.0.3", 50000), 0.0)
    for k in range(3):
        r.datagram(
            _mvn_header(2, 41 + k, 3, 1500 + round(k * 1000 / 120), 3, 2, 1, len(payload)) + payload,
            ("10.0.0.3", 50000),
            k,
        )
    frames, skeletons, _ = _split(r.tick(100.0))  # silent: ended, its rate from the time codes (whole ms at 120 Hz)
    assert skeletons[0].stream == "Ann" and skeletons[0].skeleton.names == ("Pelvis", "L5")
    assert [f.seq for f in frames] == [0, 1, 2] and any("prop" in w for w in warned) and skeletons[0].fps == 120


def _neuron_header(count: int, disp: int, ref: int, avatar: int, name: bytes, frame: int) -> bytes:
    """The manual's BVH data header, field by field (little-endian)."""
    return (
        struct.pack("<H", 0xDDFF)  # Token1
        + bytes([0, 0, 0, 1])  # DataVersion: build, revision, minor, major
        + struct.pack("<H", count)  # DataCount
        + bytes([disp, ref])  # WithDisp, WithReference
        + struct.pack("<I", avatar)  # AvatarIndex
        + name.ljust(32, b"\0")  # AvatarName[32]
        + struct.pack("<I", frame)  # FrameIndex
        + b"\0" * 12  # Reserved, Reserved1, Reserved2
        + struct.pack("<H", 0xEEFF)  # Token2
    )  # fmt: skip


def test_neuron_decodes_datagrams_laid_out_as_the_manual_says():
    j = len(neuron.BONES)
    assert j == 59 and neuron.HEADER.size == 64
    rng = np.random.default_rng(1)
    angles = rng.uniform(-80, 80, size=(j, 3))  # Y X Z, degrees
    pos = rng.uniform(-50, 50, size=(j, 3))  # centimetres
    values = np.concatenate([pos, angles], axis=1).ravel()
    reference = np.arange(6.0)
    data = _neuron_header(6 + 6 * j, 1, 1, 2, b"Ann", 99) + np.concatenate([reference, values]).astype("<f4").tobytes()
    f = neuron.decode(data)
    assert (f.avatar, f.name, f.frame, f.displacement) == (2, "Ann", 99, True)
    np.testing.assert_allclose(f.translations, pos.astype(np.float32) / 100, rtol=1e-6)
    from scipy.spatial.transform import Rotation

    expected = Rotation.from_euler("YXZ", angles.astype(np.float32), degrees=True).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(f.rotations * expected, axis=1)), 1.0, atol=1e-6)
    # without displacement: the root's 6, then 3 per bone
    flat = np.concatenate([pos[0], angles[0], angles[1:].ravel()])
    g = neuron.decode(_neuron_header(len(flat), 0, 0, 0, b"", 1) + flat.astype("<f4").tobytes())
    assert not g.displacement and g.translations.shape == (1, 3)
    np.testing.assert_allclose(np.abs(np.sum(g.rotations * expected, axis=1)), 1.0, atol=1e-6)
    with pytest.raises(ProtocolError, match="needs the actor's skeleton"):
        NeuronDecoder().datagram(_neuron_header(len(flat), 0, 0, 0, b"", 1) + flat.astype("<f4").tobytes(), "h", 0.0)


def test_neuron_without_displacement_takes_the_actors_bvh(walk, tmp_path):
    """The actor's hierarchy from a BVH (as Axis exports it): its offsets, the datagram's rotations."""
    sender = NeuronSender(walk, "127.0.0.1", 9, displacement=False)
    sender.close()  # only its frames are used
    from replay.skeleton import Skeleton

    names, parents = neuron.BONES, np.array([-1] + [neuron.BONES.index(neuron.PARENT[b]) for b in neuron.BONES[1:]])
    offsets = sender.translations[0] * 100  # centimetres, as Axis writes them
    skeleton = Skeleton(names, parents, offsets, tuple(() for _ in names), np.zeros(len(names), dtype=bool))
    r = NeuronDecoder(skeleton=skeleton)
    for k in range(3):
        t, q = sender.translations[k], sender.rotations[k]
        r.datagram(neuron.encode(0, "Avatar", k, t, q, displacement=False), ("10.0.0.4", 7002), float(k))
    frames, skeletons, errors = _split(r.tick(100.0))
    assert not errors and len(frames) == 3
    rows = [names.index(b) for b in sender.body.bones]
    for k, f in enumerate(frames):
        np.testing.assert_allclose(f.positions[rows], sender.body.world_pos[k], atol=2e-3)


# -- the receivers' edge cases ---------------------------------------------------------------------


def test_a_new_natnet_description_rebuilds_that_stream_and_a_global_skeleton_is_read_as_global():
    warned: list[str] = []
    r = NatNetDecoder(fps=120.0, warn=warned.append)
    r.datagram(natnet.encode_server_info("Motive", (3, 1, 0, 0), V41), MOTIVE, 0.0)
    r.datagram(natnet.encode_model(SKELETONS, V41), MOTIVE, 0.0)
    r.datagram(natnet_frame(0), MOTIVE, 0.0)
    grown = natnet.SkeletonDescription(
        "Bob", 1, SKELETONS[0].bones + (natnet.BoneDescription("Bob_Chest", 3, 2, (0.0, 0.2, 0.0)),)
    )
    r.datagram(natnet.encode_model([grown], V41), MOTIVE, 0.1)
    three = np.array([[0.0, 1.0, 0.0], [0.0, 1.1, 0.0], [0.0, 1.3, 0.0]])  # world positions: Motive's "Global"
    r.datagram(natnet_frame(1, positions=three), MOTIVE, 0.1)
    frames, skeletons, errors = _split(r.messages())
    assert not errors
    assert [s.skeleton.names for s in skeletons] == [("Bob_Hip", "Bob_Ab"), ("Bob_Hip", "Bob_Ab", "Bob_Chest")]
    assert {s.stream for s in skeletons} == {"Bob"} and frames[-1].skeleton_id == skeletons[-1].skeleton_id
    assert any("new body of 3 bones" in w for w in warned) and any("global" in w for w in warned)
    np.testing.assert_allclose(frames[-1].positions, three, atol=1e-6)


def test_natnet_frames_before_the_server_info_or_a_description_are_counted_in_a_line():
    warned: list[str] = []
    r = NatNetDecoder(fps=120.0, warn=warned.append)
    r.datagram(natnet_frame(0), MOTIVE, 0.0)
    r.datagram(natnet.encode_server_info("Motive", (3, 1, 0, 0), V41), MOTIVE, 0.0)
    r.datagram(natnet_frame(1), MOTIVE, 0.0)
    r.datagram(natnet_frame(2), MOTIVE, 0.0)
    assert r.requests(5.0)[0] == natnet.request(natnet.NAT_REQUEST_MODELDEF)
    r.datagram(natnet.encode_model(SKELETONS, V41), MOTIVE, 0.0)
    assert any("1 frame(s) came before the server's version" in w for w in warned)
    assert any("2 frame(s) of skeleton 'Bob' came before its description" in w for w in warned)


@pytest.mark.parametrize("kind", sorted(GARBAGE))
def test_every_malformed_datagram_is_one_line_and_the_decoder_goes_on(kind):
    make = {"natnet": NatNetDecoder, "mvn": MvnDecoder, "rokoko": RokokoDecoder, "neuron": NeuronDecoder}[kind]
    r = make(fps=120.0)
    sender = ("10.0.0.9", 1)
    valid = VALID[kind]()
    before = [item for d in valid for item in r.feed(d, sender, 0.0)]
    for name, data in GARBAGE[kind]().items():
        with pytest.raises(ProtocolError) as e:
            r.datagram(data, sender, 0.0)
        assert "\n" not in str(e.value) and len(str(e.value)) < 300, name
        (item,) = r.feed(data, sender, 0.0)  # fed, it is one item: its error, and nothing else of it
        assert isinstance(item[0], ProtocolError) and str(item[0]) == str(e.value), name
    after = r.feed(valid[-1], sender, 1.0) + r.tick(1.0)  # and the next good one is read
    assert len(_split(before)[0]) > 0 and len(_split(after)[0]) >= 1


# -- the humanoid map, the recorder, the command line ---------------------------------------------


def test_each_systems_own_bone_names_map_to_the_humanoid_bones_its_sender_names():
    from replay.bonemap import map_skeleton
    from replay.humanoid import human_parent
    from replay.playback.studio import MOTIVE_NAMES, MVN_NAMES, NEURON_NAMES, ROKOKO_NAMES
    from replay.skeleton import Skeleton
    from replay.wire.bodies import parents_among as _parents

    def mapped(names, parents) -> dict[str, str]:
        n = len(names)
        sk = Skeleton(names, np.array(parents), np.zeros((n, 3)), tuple(() for _ in names), np.zeros(n, dtype=bool))
        m = map_skeleton(sk)
        assert not m.missing and not m.guessed_sides
        return {names[j]: b for b, j in m.pairs}

    humanoid = tuple(MOTIVE_NAMES)
    motive = tuple(f"Skeleton_{MOTIVE_NAMES[b]}" for b in humanoid)
    parents = [-1] + [humanoid.index(human_parent(b, set(humanoid))) for b in humanoid[1:]]
    assert mapped(motive, parents) == {f"Skeleton_{v}": k for k, v in MOTIVE_NAMES.items()}
    segments = tuple(mvn.SEGMENTS.values())
    tree = {mvn.SEGMENTS[i]: mvn.SEGMENTS.get(p) for i, p in mvn.PARENT.items()}
    assert mapped(segments, _parents(segments, tree)) == {v: k for k, v in MVN_NAMES.items()}
    body = tuple(j for j in rokoko.BODY if "Thumb" not in j and "Index" not in j and "Middle" not in j)
    body = tuple(j for j in body if "Ring" not in j and "Little" not in j)
    assert mapped(body, _parents(body, rokoko.PARENT)) == {v: k for k, v in ROKOKO_NAMES.items()}
    assert mapped(neuron.BONES, _parents(neuron.BONES, neuron.PARENT)) == {v: k for k, v in NEURON_NAMES.items()}


@pytest.mark.parametrize("kind", ["natnet", "rokoko"])
def test_a_take_recorded_through_a_studio_source_is_a_rig_of_the_source_motion(kind, walk, tmp_path):
    """The monitor with a recorder tap: the BVH it writes has rotation channels, and read back its
    bones are where the sender put them."""
    from replay import read_bvh
    from stream.live.monitor import Monitor
    from stream.roles import Roles
    from stream.sinks.recorder import Recorder

    warned: list[str] = []
    source, sender = _open(kind, walk, warned)
    try:
        serve = sender.serve if kind == "natnet" else None
        items = _pump(source, lambda k: sender.frame("walk", 1, k, walk.fps, 0, None), walk.n_frames, serve)
        items += source.tick(time.perf_counter() + 10)
    finally:
        source.close()
        sender.close()
    recorder = Recorder(tmp_path, warned.append)
    monitor = Monitor()
    Roles.of([recorder], warned.append).deliver(monitor.handle(items))
    recorder.close()
    assert monitor.counts.frames == walk.n_frames and monitor.counts.ended == 1, warned
    (path,) = tmp_path.glob("*.bvh")
    take = read_bvh(path)
    assert take.n_frames == walk.n_frames and all("Xrotation" in c for c in take.skeleton.channels[:1])
    names = [(f"Skeleton_{b}" if kind == "natnet" else b) for b in sender.body.bones]
    got = take.positions[:, [take.skeleton.index(n) for n in names]] * take.metres_per_unit
    assert np.abs(got - sender.body.world_pos).max() / (walk.height * walk.metres_per_unit) < 1e-3


@pytest.mark.slow
def test_one_monitor_takes_a_natnet_stage_and_a_vmc_avatar_at_once(tmp_path):
    import re
    import subprocess

    from piped import PipeLines
    from test_vmc import KFM

    server = subprocess.Popen(
        [KFM, "replay", str(DEMO_CLIP), "--natnet", "0", "--wait", str(TIMEOUT), "--speed", "2"],
        stderr=subprocess.PIPE,
        text=True,
    )
    monitor = None
    try:
        served = PipeLines(server.stderr)
        port = re.search(r"to udp://127\.0\.0\.1:(\d+)", served.line_with("to udp://", TIMEOUT)).group(1)
        monitor = subprocess.Popen(
            [KFM, "monitor", "--natnet", f"127.0.0.1:{port}", "--vmc", "0", "--events", "", "--until-end"]
            + ["--print-events", "--stats-every", "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # both pipes read whole on threads: "listening" and the server's version can come in one
        # chunk, and a readline() then communicate() lost the second (CI)
        printed, said = PipeLines(monitor.stdout), PipeLines(monitor.stderr)
        vmc = re.search(r"vmc udp://127\.0\.0\.1:(\d+)", said.line_with("listening", TIMEOUT)).group(1)
        r = subprocess.run(
            [KFM, "replay", str(DEMO_CLIP), "--vmc", f"127.0.0.1:{vmc}", "--speed", "2"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
        assert r.returncode == 0, r.stderr
        assert server.wait(TIMEOUT) == 0, served.rest(TIMEOUT)
        assert monitor.wait(TIMEOUT) == 0, said.rest(TIMEOUT)
        out, err = printed.rest(TIMEOUT), said.rest(TIMEOUT)
    finally:
        for p in (server, monitor):
            if p is not None:
                p.kill()
                p.wait(TIMEOUT)
    streams = {json.loads(x)["stream"] for x in out.splitlines()}
    assert streams == {"Skeleton", "vmc-127.0.0.1"}, err
    assert "ended 2" in err and "decode_errors 0" in err and "NatNet 4.1" in err, err


@pytest.mark.parametrize(
    "argv, says",
    [
        (["monitor", "--natnet-multicast"], "--natnet-multicast is for --natnet"),
        (["monitor", "--neuron-skeleton", "x.bvh"], "--neuron-skeleton and --neuron-fps are for --neuron"),
        (["monitor", "--natnet", "host:99999"], "the port from 1 to 65535"),
        (["replay", str(DEMO_CLIP), "--rokoko-lz4"], "--rokoko-lz4 is for --rokoko"),
        (["replay", str(DEMO_CLIP), "--mvn", "nowhere"], "--mvn"),
        (["replay", str(DEMO_CLIP), "--natnet", "0", "--natnet-version", "2.9"], "invalid choice"),
    ],
)
def test_studio_flags_that_do_not_go_together_are_refused_with_a_line(argv, says):
    import subprocess

    from test_vmc import KFM

    r = subprocess.run(
        [KFM, *argv, "--help-not"] if False else [KFM, *argv], capture_output=True, text=True, timeout=TIMEOUT
    )
    assert r.returncode == 2 and says in r.stderr, r.stderr


MULTICAST_SCRIPT = """
import select, sys, time
sys.path.insert(0, {tests!r})
from replay import load_motion
from replay.data import DEMO_CLIP
from replay.playback.studio import NatNetServer
from replay.wire import FrameMessage
from stream.sources import NatNetConfig

walk = load_motion(DEMO_CLIP)
server = NatNetServer(walk, "127.0.0.1", 0, multicast="239.255.42.99")
source = NatNetConfig(command_port=server.port, multicast="239.255.42.99", interface="127.0.0.1").open(None, print)
deadline = time.monotonic() + 30
while not server.wait_for_subscriber(0.05):
    assert time.monotonic() < deadline
    source.receive(100)
    source.tick(time.perf_counter())
items = []
for k in range(40):
    server.frame("walk", 1, k, walk.fps, 0, None)
while sum(isinstance(m, FrameMessage) for m, _ in items) < 40 and time.monotonic() < deadline:
    select.select([source.socket], [], [], 1.0)
    items += source.receive(1000) + source.tick(time.perf_counter())
    server.serve()
print("frames", sum(isinstance(m, FrameMessage) for m, _ in items), "clients", len(server.clients))
"""


@pytest.mark.slow
def test_natnet_frames_multicast_to_motives_group_arrive_in_a_namespace_of_their_own():
    """Motive's default: the frames to 239.255.42.99:1511. Run in a network namespace of its own
    (its loopback up, multicast on it), so nothing leaves the machine and the fixed port is its own."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    if not (shutil.which("unshare") and shutil.which("ip")):
        pytest.skip("needs unshare and ip (iproute2)")
    setup = "ip link set lo up && ip link set lo multicast on && ip route add 239.0.0.0/8 dev lo"
    code = MULTICAST_SCRIPT.format(tests=str(Path(__file__).parent))
    r = subprocess.run(
        ["unshare", "--net", "--map-root-user", "sh", "-c", f'{setup} && exec {sys.executable} -c "$0"', code],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if r.returncode and "unshare" in r.stderr and "Operation not permitted" in r.stderr:
        pytest.skip(f"no network namespaces here: {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    assert "frames 40 clients 1" in r.stdout, r.stdout + r.stderr


def test_several_characters_and_actors_in_one_scene_are_several_streams():
    p = np.array([[0.0, 1.0, 0.0], [0.0, 1.1, 0.0]])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    r = MvnDecoder(fps=120.0)
    for k in range(3):
        for character in (0, 1):
            r.datagram(mvn.encode_pose(k, k / 120, character, np.array([1, 2]), p + character, q), ("10.0.0.5", 1), k)
    frames, skeletons, _ = _split(r.messages())
    assert sorted(s.stream for s in skeletons) == ["mvn-0", "mvn-1"] and len(frames) == 6
    rokoko_receiver = RokokoDecoder()
    actors = [("Ann", ("hip", "spine"), p, q), ("Bob", ("hip", "spine"), p + 1, q)]
    for k in range(3):
        rokoko_receiver.datagram(rokoko.encode(60, k / 60, actors), ("10.0.0.6", 1), k / 60)
    frames, skeletons, _ = _split(rokoko_receiver.messages())
    assert sorted(s.stream for s in skeletons) == ["Ann", "Bob"] and {f.stream for f in frames} == {"Ann", "Bob"}


def test_a_signalling_nan_among_the_floats_is_refused_as_not_finite():
    """Any four bytes can spell a signalling NaN, whose conversion to float64 raises numpy's
    floating-point warning (an error in the tests): each binary decoder refuses it with its line
    instead (found by the hypothesis fuzz test on an MVN datagram)."""
    snan = np.array([0x7F8CCCCD], dtype=np.uint32)
    pose = mvn.encode_pose(1, 0.0, 0, [1, 2], np.array([[1.5, 0, 0], [0, 1, 0]]), np.tile([0.0, 0, 0, 1], (2, 1)))
    values = neuron.frame_values(np.full((59, 3), 1.5), np.tile([0.0, 0, 0, 1], (59, 1)))
    frame = neuron.encode_values(0, "Ann", 1, values)
    for decode, data, order in ((mvn.decode, pose, ">"), (neuron.decode, frame, "<")):
        decode(data)  # valid as sent
        bad = data[:-4] + snan.astype(order + "u4").tobytes()  # each ends with floats: the last one a NaN
        with pytest.raises(ProtocolError, match="must be finite"):
            decode(bad)
