"""Xsens MVN's real-time network streaming (MVN Analyze / Animate's network streamer, UDP port 9763):
the datagrams, decoded and built. Pure: :mod:`stream.sources.mvn` receives, :mod:`replay.playback.studio`
sends a file as MVN would.

As Xsens' "MVN real-time network streaming protocol specification" (document MV0305P) lays them
out, big-endian throughout. Every datagram starts with a 24-byte header (the spec's "Header"
table): the ID string (6 bytes, ``MXTP`` and the two-digit message type), the sample counter
(uint32), the datagram counter (uint8; its top bit marks a sample's last datagram), the number of
items (uint8), the time code (uint32, ms since the capture started), the character ID (uint8), the
number of body segments, of props and of finger segments (uint8 each), 2 reserved bytes and the
payload's size (uint16). The payloads (the spec's tables of each message type):

- type 02, "Pose data (quaternion)": per item the segment ID (int32), its position x y z (float32,
  metres) and orientation q1 q2 q3 q4 (float32, the scalar q1 first), global, Z up;
- type 03, "Pose data (point positions)": per item the point ID (int32) and its position x y z;
- type 12, "Character meta data": text lines ``key:value`` (``name:``, ``xmid:``, ``color:``);
- type 13, "Scale information": the null pose, a segment count (int32) and per segment its name
  (int32 length, then that many bytes) and origin x y z, then the point definitions (not needed here).

Items are the body segments first (the 23 of the spec's "Segment IDs" appendix: 1 Pelvis ... 23
LeftToe), then props, then finger segments; only the body's are kept.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from replay.wire.binary import Reader, widen
from replay.wire.messages import ProtocolError

__all__ = [
    "DEFAULT_PORT",
    "HEADER",
    "PARENT",
    "SEGMENTS",
    "Datagram",
    "decode",
    "encode_meta",
    "encode_pose",
    "encode_scale",
    "y_up",
    "z_up",
]

DEFAULT_PORT = 9763
#: The header: ID string, sample counter, datagram counter, items, time code, character ID, body
#: segments, props, finger segments, reserved, payload size.
HEADER = struct.Struct(">6sIBBIBBBB2sH")
#: The body's segments by ID (the spec's "Segment IDs"), in ID order: parents come first.
SEGMENTS: dict[int, str] = dict(
    enumerate(
        (
            "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head",
            "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
            "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
            "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
            "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
        ),
        start=1,
    )
)  # fmt: skip
#: Each segment's parent segment ID (0: the root).
PARENT: dict[int, int] = {1: 0, 2: 1, 3: 2, 4: 3, 5: 4, 6: 5, 7: 6, 8: 5, 9: 8, 10: 9, 11: 10, 12: 5, 13: 12}
PARENT |= {14: 13, 15: 14, 16: 1, 17: 16, 18: 17, 19: 18, 20: 1, 21: 20, 22: 21, 23: 22}
_POSE = np.dtype([("id", ">i4"), ("pos", ">f4", 3), ("quat", ">f4", 4)])
_POINT = np.dtype([("id", ">i4"), ("pos", ">f4", 3)])
#: Z up (MVN) to Y up (this project), both right-handed: (x, y, z) -> (x, z, -y).
_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class Datagram(NamedTuple):
    kind: int  # the message type: 2, 3, 12, 13, ...
    sample: int
    last: bool  # the sample's last datagram
    time: float  # seconds (the time code)
    character: int
    ids: NDArray | None  # (n,) body segment IDs (types 2 and 3)
    positions: NDArray | None  # (n, 3) metres, Y up
    rotations: NDArray | None  # (n, 4) x y z w, Y up (type 2)
    meta: dict[str, str] | None  # type 12
    names: dict[int, str] | None  # type 13: segment ID -> name
    extra: int  # props and finger segments skipped


def y_up(positions: NDArray, quaternions_wxyz: NDArray | None = None) -> tuple[NDArray, NDArray | None]:
    """MVN's Z-up positions (..., 3) and scalar-first quaternions (..., 4) as Y-up, scalar last."""
    p = positions @ _TO_Y.T
    if quaternions_wxyz is None:
        return p, None
    v = quaternions_wxyz[..., 1:] @ _TO_Y.T
    return p, np.concatenate([v, quaternions_wxyz[..., :1]], axis=-1)


def z_up(positions: NDArray, quaternions_xyzw: NDArray) -> tuple[NDArray, NDArray]:
    """The inverse of :func:`y_up`: Y-up positions and scalar-last quaternions as MVN's."""
    p = positions @ _TO_Y
    v = quaternions_xyzw[..., :3] @ _TO_Y
    return p, np.concatenate([quaternions_xyzw[..., 3:], v], axis=-1)


def decode(data: bytes) -> Datagram:
    """One datagram; ProtocolError for anything malformed."""
    if len(data) < HEADER.size:
        raise ProtocolError(f"MVN: a datagram of {len(data)} bytes, shorter than the {HEADER.size}-byte header")
    ident, sample, counter, items, time_code, character, body, props, fingers, _, size = HEADER.unpack_from(data)
    if ident[:4] != b"MXTP" or not ident[4:].isdigit():
        raise ProtocolError(f"MVN: the ID string is {bytes(ident)[:6]!r}, not MXTP and a type number")
    kind = int(ident[4:])
    if size != len(data) - HEADER.size:
        raise ProtocolError(f"MVN MXTP{kind:02d}: the header says {size} payload bytes, {len(data) - HEADER.size} came")
    r = Reader(data, f"MVN MXTP{kind:02d}", ">", HEADER.size)
    ids = positions = rotations = None
    meta = names = None
    extra = 0
    if kind in (2, 3):
        dtype = _POSE if kind == 2 else _POINT
        if items * dtype.itemsize != size:
            raise r.fail("items", f"{items} items of {dtype.itemsize} bytes, {size} bytes of payload")
        a = r.array(dtype, items, "items")
        keep = min(body, items) if body else items  # before MVN 2019 the header has no segment count: all body
        extra = items - keep
        a = a[:keep]
        ids = a["id"].astype(np.int64)
        if len(set(ids.tolist())) != len(ids) or not all(i in SEGMENTS for i in ids.tolist()):
            raise r.fail("segment IDs", f"{sorted(set(ids.tolist()))[:8]}: expected distinct IDs from 1 to 23")
        p = widen(a["pos"])
        q = widen(a["quat"]) if kind == 2 else None
        if not np.isfinite(p).all() or (q is not None and not np.isfinite(q).all()):
            raise r.fail("items", "values must be finite")
        positions, rotations = y_up(p, q)
    elif kind == 12:
        text = r.raw(size, "meta data").decode("utf-8", errors="replace")
        meta = {}
        for line in text.replace("\0", "").splitlines()[:64]:
            key, sep, value = line.partition(":")
            if sep:
                meta[key.strip()[:64]] = value.strip()[:256]
    elif kind == 13:
        names = {}
        n = r.count("segment count", 16)
        for k in range(min(n, 64)):
            length = r.count("segment name length", 1)
            name = r.raw(min(length, 256), "segment name").decode("utf-8", errors="replace")
            r.skip(length - min(length, 256), "segment name")
            r.floats(3, "segment origin")
            if k + 1 in SEGMENTS:
                names[k + 1] = name
    return Datagram(
        kind, sample, bool(counter & 0x80), time_code / 1000.0, character, ids, positions, rotations, meta, names, extra
    )


def _header(kind: int, sample: int, items: int, time: float, character: int, body: int, payload: bytes) -> bytes:
    ms = int(round(time * 1000)) & 0xFFFFFFFF
    head = HEADER.pack(
        b"MXTP%02d" % kind, sample & 0xFFFFFFFF, 0x80, items, ms, character, body, 0, 0, b"\0\0", len(payload)
    )
    return head + payload


def encode_pose(sample: int, time: float, character: int, ids, positions: NDArray, rotations: NDArray | None) -> bytes:
    """Type 02 (with ``rotations``, scalar last, Y up, as this project's) or type 03 (positions only)."""
    p = np.asarray(positions, dtype=np.float64)
    if rotations is None:
        a = np.zeros(len(ids), dtype=_POINT)
        a["id"], a["pos"] = ids, p @ _TO_Y
        return _header(3, sample, len(ids), time, character, len(ids), a.tobytes())
    zp, zq = z_up(p, np.asarray(rotations, dtype=np.float64))
    a = np.zeros(len(ids), dtype=_POSE)
    a["id"], a["pos"], a["quat"] = ids, zp, zq
    return _header(2, sample, len(ids), time, character, len(ids), a.tobytes())


def encode_meta(character: int, name: str, sample: int = 0) -> bytes:
    """Type 12: ``name:NAME`` (and an ``xmid:`` of the character)."""
    payload = f"name:{name}\nxmid:{character}\n".encode()
    return _header(12, sample, 0, 0.0, character, 0, payload)


def encode_scale(character: int, names: dict[int, str], origins: NDArray) -> bytes:
    """Type 13: the null pose (each segment's name and origin, Y-up in, MVN's axes out), no points."""
    rows = [struct.pack(">i", len(names))]
    for (_, name), origin in zip(sorted(names.items()), np.asarray(origins) @ _TO_Y):
        raw = name.encode()
        rows.append(struct.pack(">i", len(raw)) + raw + struct.pack(">3f", *origin))
    rows.append(struct.pack(">i", 0))
    return _header(13, 0, 0, 0.0, character, 0, b"".join(rows))
