"""OptiTrack NatNet (Motive's streaming protocol), versions 3.0 to 4.2: the packets a client and a
server exchange, decoded and built. Pure: :mod:`stream.sources.natnet` receives,
:mod:`replay.playback.natnet` serves a file as Motive would.

Every packet is ``uint16 message id, uint16 payload bytes, payload``, little-endian. A client sends
``NAT_CONNECT`` to the server's command port (1510); the server answers ``NAT_SERVERINFO`` (the
application's name and version, the NatNet version the rest is laid out in), and
``NAT_REQUEST_MODELDEF`` with ``NAT_MODELDEF``: the data descriptions, each skeleton's name and id
and its bones' names, ids, parents' ids and offsets from the parent (metres). Frames
(``NAT_FRAMEOFDATA``) go to the data port (1511) on the multicast group (239.255.42.99), or in
unicast to the address the client's requests came from. A frame holds, in order: marker sets,
unlabeled markers, rigid bodies, skeletons (each bone ``(skeleton id << 16) | bone id``, position,
quaternion x y z w, error, flags), assets (4.1+), labeled markers, force plates, devices, and a
suffix with the timecode and the frame's timestamp (seconds). From 4.1 each section's count is
followed by its size in bytes, and each data description's type by its size.

The layouts are those the NatNet SDK documents (its ``NatNetTypes.h`` and packet client sample);
``natnet`` (TimSchneider42/python-natnet-client, on PyPI) decodes them independently, and the tests
check this module against it.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_JOINTS
from replay.wire.binary import Reader
from replay.wire.messages import ProtocolError

__all__ = [
    "COMMAND_PORT",
    "DATA_PORT",
    "MULTICAST_GROUP",
    "NAT_CONNECT",
    "NAT_FRAMEOFDATA",
    "NAT_KEEPALIVE",
    "NAT_MODELDEF",
    "NAT_REQUEST_MODELDEF",
    "NAT_SERVERINFO",
    "BoneDescription",
    "FrameOfData",
    "ServerInfo",
    "SkeletonData",
    "SkeletonDescription",
    "decode_frame",
    "decode_model",
    "decode_server_info",
    "encode_frame",
    "encode_model",
    "encode_server_info",
    "packet",
    "read_packet",
    "request",
]

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE = 0, 1, 2, 3
NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_FRAMEOFDATA = 4, 5, 6, 7
NAT_MESSAGESTRING, NAT_DISCONNECT, NAT_KEEPALIVE, NAT_UNRECOGNIZED_REQUEST = 8, 9, 10, 100
#: The versions whose layouts this module knows.
VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
#: Data description types.
MARKER_SET, RIGID_BODY, SKELETON, FORCE_PLATE, DEVICE, CAMERA, ASSET = range(7)
_KINDS = {MARKER_SET: "marker sets", RIGID_BODY: "rigid bodies", FORCE_PLATE: "force plates", DEVICE: "devices"}
_KINDS |= {CAMERA: "cameras", ASSET: "assets"}

#: A bone's (or rigid body's) data in a frame, 3.0+: id, position, quaternion, mean error, flags.
BONE = np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("rot", "<f4", 4), ("error", "<f4"), ("params", "<i2")])
#: A labeled marker in a frame, 3.0+: id, position, size, flags, residual.
MARKER = np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("size", "<f4"), ("params", "<i2"), ("residual", "<f4")])


class ServerInfo(NamedTuple):
    application: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]


class BoneDescription(NamedTuple):
    name: str
    id: int
    parent: int  # the parent bone's id (0 or an id not among the bones: the root)
    offset: tuple[float, float, float]  # from the parent, metres


class SkeletonDescription(NamedTuple):
    name: str
    id: int
    bones: tuple[BoneDescription, ...]


class SkeletonData(NamedTuple):
    id: int
    bones: NDArray  # (n,) of BONE


class FrameOfData(NamedTuple):
    frame: int
    skeletons: tuple[SkeletonData, ...]
    timestamp: float  # seconds
    others: frozenset[str]  # the other sections that were not empty
    models_changed: bool  # the suffix's "tracked models changed" flag


# Packets -------------------------------------------------------------------------------------------


def packet(message_id: int, payload: bytes = b"") -> bytes:
    """One packet; its size field is the payload's bytes modulo 2**16 (frames may be larger)."""
    return struct.pack("<HH", message_id, len(payload) & 0xFFFF) + payload


def request(message_id: int, text: str = "") -> bytes:
    """A client's request (connect: ``Ping``) as the SDK's clients send it: a NUL-terminated string."""
    return packet(message_id, text.encode() + b"\0")


def read_packet(data: bytes) -> tuple[int, memoryview]:
    """(message id, payload) of one datagram; ProtocolError when its size field disagrees."""
    if len(data) < 4:
        raise ProtocolError(f"NatNet: a packet of {len(data)} bytes, shorter than its 4-byte header")
    message_id, size = struct.unpack_from("<HH", data)
    if size != (len(data) - 4) & 0xFFFF:
        raise ProtocolError(f"NatNet: message {message_id} says {size} bytes, {len(data) - 4} came")
    return message_id, memoryview(data)[4:]


def _version(version: tuple[int, ...]) -> tuple[int, int]:
    v = (int(version[0]), int(version[1]))
    if not (3, 0) <= v <= (4, 2):
        raise ProtocolError(f"NatNet {v[0]}.{v[1]}: only versions 3.0 to 4.2 are known")
    return v


# Server info -------------------------------------------------------------------------------------


def encode_server_info(application: str, app_version, natnet_version, data_port=DATA_PORT, multicast=False) -> bytes:
    """``NAT_SERVERINFO``: name (256 bytes), versions (4 bytes each), clock frequency, data port,
    multicast flag and group."""
    name = application.encode()[:255].ljust(256, b"\0")
    group = bytes(int(x) for x in MULTICAST_GROUP.split("."))
    tail = struct.pack("<QHB", 1_000_000_000, data_port, int(multicast)) + group
    return packet(NAT_SERVERINFO, name + bytes(app_version) + bytes(natnet_version) + tail)


def decode_server_info(payload: bytes | memoryview) -> ServerInfo:
    r = Reader(payload, "NatNet server info")
    application = r.fixed_str(256, "application name")
    app = tuple(r.unpack("4B", "application version"))
    natnet = tuple(r.unpack("4B", "NatNet version"))
    return ServerInfo(application, app, natnet)  # type: ignore[arg-type]


# Data descriptions -------------------------------------------------------------------------------


def _rigid_body_description(r: Reader, v: tuple[int, int]) -> BoneDescription:
    name = r.cstr("rigid body name")
    ident, parent = r.i32("rigid body id"), r.i32("parent id")
    offset = tuple(r.floats(3, "offset").tolist())
    if v >= (4, 2):
        r.skip(16, "rigid body rotation")
    n = r.count("rigid body markers", 16)
    r.skip(16 * n, "marker positions and labels")
    if v >= (4, 0):
        for _ in range(n):
            r.cstr("marker name")
    return BoneDescription(name, ident, parent, offset)  # type: ignore[arg-type]


def _skip_description(r: Reader, kind: int, v: tuple[int, int]) -> None:
    """Read past a description that is not a skeleton (before 4.1 it has no size to skip by)."""
    if kind == MARKER_SET:
        r.cstr("marker set name")
        for _ in range(r.count("markers", 1)):
            r.cstr("marker name")
    elif kind == RIGID_BODY:
        _rigid_body_description(r, v)
    elif kind == FORCE_PLATE:
        r.i32("plate id"), r.cstr("serial number")
        r.skip(4 * (2 + 3 + 144 + 12) + 8, "plate geometry, calibration, corners and types")
        for _ in range(r.count("channels", 1)):
            r.cstr("channel name")
    elif kind == DEVICE:
        r.i32("device id"), r.cstr("device name"), r.cstr("serial number")
        r.skip(8, "device and channel types")
        for _ in range(r.count("channels", 1)):
            r.cstr("channel name")
    elif kind == CAMERA:
        r.cstr("camera name")
        r.skip(28, "camera position and orientation")
    elif kind == ASSET:
        r.cstr("asset name")
        r.skip(8, "asset type and id")
        for _ in range(r.count("asset rigid bodies", 20)):
            _rigid_body_description(r, v)
        for _ in range(r.count("asset markers", 23)):
            r.cstr("marker name")
            r.skip(22, "marker id, position, size and flags")
    else:
        raise r.fail("data description", f"unknown type {kind}")


def decode_model(
    payload: bytes | memoryview, version: tuple[int, ...]
) -> tuple[tuple[SkeletonDescription, ...], frozenset[str]]:
    """The skeletons of ``NAT_MODELDEF`` and the kinds of the other descriptions it had."""
    v = _version(version)
    r = Reader(payload, "NatNet data descriptions")
    skeletons, others = [], set()
    for _ in range(r.count("descriptions", 4)):
        kind = r.i32("description type")
        size = r.count("description size", 1) if v >= (4, 1) else None
        start = r.at
        if kind == SKELETON:
            name, ident = r.cstr("skeleton name"), r.i32("skeleton id")
            n = r.count("skeleton bones", 24)
            if n > MAX_JOINTS:
                raise r.fail("skeleton bones", f"{n}, more than {MAX_JOINTS}")
            skeletons.append(SkeletonDescription(name, ident, tuple(_rigid_body_description(r, v) for _ in range(n))))
        elif size is not None:
            r.skip(size, "description")
            others.add(_KINDS.get(kind, f"type {kind}"))
        else:
            _skip_description(r, kind, v)
            others.add(_KINDS[kind])
        if size is not None and r.at - start != size:
            raise r.fail("description", f"said {size} bytes, held {r.at - start}")
    return tuple(skeletons), frozenset(others)


def _bone_description(b: BoneDescription, v: tuple[int, int]) -> bytes:
    out = b.name.encode() + b"\0" + struct.pack("<ii3f", b.id, b.parent, *b.offset)
    if v >= (4, 2):
        out += struct.pack("<4f", 0.0, 0.0, 0.0, 1.0)
    return out + struct.pack("<i", 0)  # no markers


def encode_model(skeletons: list[SkeletonDescription], version: tuple[int, ...]) -> bytes:
    """``NAT_MODELDEF`` with these skeletons (and nothing else)."""
    v = _version(version)
    parts = [struct.pack("<i", len(skeletons))]
    for s in skeletons:
        body = s.name.encode() + b"\0" + struct.pack("<ii", s.id, len(s.bones))
        body += b"".join(_bone_description(b, v) for b in s.bones)
        parts.append(struct.pack("<i", SKELETON) + (struct.pack("<i", len(body)) if v >= (4, 1) else b"") + body)
    return packet(NAT_MODELDEF, b"".join(parts))


# Frames ------------------------------------------------------------------------------------------


def _section(r: Reader, v: tuple[int, int], what: str, each: int) -> tuple[int, int | None]:
    n = r.count(what, each)
    size = r.count(f"{what} size", 1) if v >= (4, 1) else None
    return n, size


def _sized(r: Reader, size: int | None, start: int, what: str) -> None:
    if size is not None and r.at - start != size:
        raise r.fail(what, f"said {size} bytes, held {r.at - start}")


def _channels(r: Reader, what: str) -> None:
    r.i32(f"{what} id")
    for _ in range(r.count(f"{what} channels", 4)):
        r.skip(4 * r.count(f"{what} samples", 4), f"{what} samples")


def decode_frame(payload: bytes | memoryview, version: tuple[int, ...]) -> FrameOfData:
    """A ``NAT_FRAMEOFDATA`` payload in NatNet ``version``'s layout: its skeletons, its timestamp, and
    which other sections held something."""
    v = _version(version)
    r = Reader(payload, "NatNet frame")
    frame = r.i32("frame number")
    others: set[str] = set()
    _markers_and_bodies(r, v, others)
    skeletons = _skeletons(r, v)
    _after_skeletons(r, v, others)
    r.skip(8, "timecode")
    timestamp = r.f64("timestamp")
    r.skip(24, "high-resolution timestamps")
    params = r.i16("frame flags")
    if not np.isfinite(timestamp):
        raise r.fail("timestamp", "not finite")
    for s in skeletons:
        if not (np.isfinite(s.bones["pos"]).all() and np.isfinite(s.bones["rot"]).all()):
            raise r.fail("skeleton bones", f"skeleton {s.id}: values must be finite")
    return FrameOfData(frame, tuple(skeletons), timestamp, frozenset(others), bool(params & 0x02))


def _markers_and_bodies(r: Reader, v: tuple[int, int], others: set[str]) -> None:
    """The sections before the skeletons, skipped: marker sets, unlabeled markers, rigid bodies (the
    names of those that held something added to ``others``)."""
    n, size = _section(r, v, "marker sets", 5)
    start = r.at
    for _ in range(n):
        r.cstr("marker set name")
        r.skip(12 * r.count("markers", 12), "marker positions")
    _sized(r, size, start, "marker sets")
    if n:
        others.add("marker sets")
    n, size = _section(r, v, "unlabeled markers", 12)
    r.skip(12 * n, "unlabeled markers")
    if n:
        others.add("unlabeled markers")
    n, size = _section(r, v, "rigid bodies", BONE.itemsize)
    r.skip(BONE.itemsize * n, "rigid bodies")
    if n:
        others.add("rigid bodies")


def _skeletons(r: Reader, v: tuple[int, int]) -> list[SkeletonData]:
    """The skeletons section: each skeleton's id and bones."""
    n, size = _section(r, v, "skeletons", 8)
    start = r.at
    skeletons = []
    for _ in range(n):
        ident = r.i32("skeleton id")
        bones = r.count("skeleton bones", BONE.itemsize)
        skeletons.append(SkeletonData(ident, r.array(BONE, bones, "bones")))
    _sized(r, size, start, "skeletons")
    return skeletons


def _after_skeletons(r: Reader, v: tuple[int, int], others: set[str]) -> None:
    """The sections after the skeletons, skipped: assets (4.1 on), labeled markers, force plates and
    devices (the names of those that held something added to ``others``)."""
    if v >= (4, 1):
        n, size = _section(r, v, "assets", 12)
        start = r.at
        for _ in range(n):
            r.i32("asset id")
            r.skip(BONE.itemsize * r.count("asset rigid bodies", BONE.itemsize), "asset rigid bodies")
            r.skip(MARKER.itemsize * r.count("asset markers", MARKER.itemsize), "asset markers")
        _sized(r, size, start, "assets")
        if n:
            others.add("assets")
    n, size = _section(r, v, "labeled markers", MARKER.itemsize)
    r.skip(MARKER.itemsize * n, "labeled markers")
    if n:
        others.add("labeled markers")
    for what in ("force plates", "devices"):
        n, size = _section(r, v, what, 8)
        start = r.at
        for _ in range(n):
            _channels(r, what[:-1])
        _sized(r, size, start, what)
        if n:
            others.add(what)


def encode_frame(
    frame: int,
    skeletons: list[tuple[int, NDArray, NDArray, NDArray]],
    timestamp: float,
    version: tuple[int, ...],
    others: bool = False,
) -> bytes:
    """``NAT_FRAMEOFDATA``: ``skeletons`` as (skeleton id, bone ids (n,), positions (n, 3), rotations
    (n, 4) x y z w); ``others``: one marker set, unlabeled marker, rigid body, labeled marker, force
    plate and device besides (and an asset from 4.1), as a stage with more than skeletons sends."""
    v = _version(version)

    def section(count: int, body: bytes) -> bytes:
        return struct.pack("<i", count) + (struct.pack("<i", len(body)) if v >= (4, 1) else b"") + body

    def bones(ids, pos, rot) -> bytes:
        a = np.zeros(len(ids), dtype=BONE)
        a["id"], a["pos"], a["rot"], a["params"] = ids, pos, rot, 1
        return a.tobytes()

    one = bones([7], [[0.1, 1.2, 0.3]], [[0.0, 0.0, 0.0, 1.0]])
    marker = np.zeros(1, dtype=MARKER)
    marker["id"], marker["pos"], marker["size"] = 7, (0.1, 1.2, 0.3), 0.014
    channels = struct.pack("<iii2f", 3, 1, 2, 1.5, -2.5)
    parts = [struct.pack("<i", frame)]
    parts.append(section(1, b"all\0" + struct.pack("<i3f", 1, 0.1, 1.2, 0.3)) if others else section(0, b""))
    parts.append(section(1, struct.pack("<3f", 0.5, 1.0, 0.5)) if others else section(0, b""))
    parts.append(section(1, one) if others else section(0, b""))
    body = b"".join(struct.pack("<ii", s, len(ids)) + bones(ids, p, q) for s, ids, p, q in skeletons)
    parts.append(section(len(skeletons), body))
    if v >= (4, 1):
        asset = struct.pack("<ii", 9, 1) + one + struct.pack("<i", 1) + marker.tobytes()
        parts.append(section(1, asset) if others else section(0, b""))
    parts.append(section(1, marker.tobytes()) if others else section(0, b""))
    parts.append(section(1, channels) if others else section(0, b""))
    parts.append(section(1, channels) if others else section(0, b""))
    parts.append(struct.pack("<IId3Qh", 0, 0, float(timestamp), 0, 0, 0, 0))
    return packet(NAT_FRAMEOFDATA, b"".join(parts))
