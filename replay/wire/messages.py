"""The wire protocol's typed messages and the checks every decoder shares: pure, no sockets.

:class:`SkeletonMessage`, :class:`FrameMessage` and :class:`EndMessage` are what a source hands the
monitor, whatever carried them (ZeroMQ, OSC, VMC, LSL); :class:`ProtocolError` is the one error a
decoder raises, with a one-line message naming the field. The bounds are :mod:`replay.limits`' and
the ones below. The wire forms are :mod:`replay.wire.zeromq` and :mod:`replay.wire.osc`; what each
message holds is in ``docs/protocol.md``.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_JOINTS, MAX_VALUE, fps_problem, within_bounds
from replay.skeleton import Skeleton

__all__ = [
    "MAX_ASSEMBLING",
    "MAX_HEADER",
    "MAX_ID",
    "MAX_NAME",
    "MAX_SEQ",
    "MAX_SKELETON_HEADER",
    "OSC_SAFE_DATAGRAM",
    "ROTATIONS",
    "UNIT_TOLERANCE",
    "PROTOCOL_VERSION",
    "BATCH_VERSION",
    "MAX_BATCH",
    "MAX_BATCH_BYTES",
    "EndMessage",
    "FrameMessage",
    "FramesMessage",
    "Message",
    "Decoded",
    "Warn",
    "ProtocolError",
    "SkeletonMessage",
    "skeleton_header",
    # the pieces every decoder of these messages shares (replay.wire.zeromq, replay.wire.osc)
    "BAD_POSITIONS",
    "F32",
    "block_from",
    "decode_json",
    "frame_fields",
    "frames_fields",
    "int_field",
    "json_bytes",
    "number_field",
    "off_unit",
    "parse_header",
    "positions_from",
    "rotations_from",
    "shorten",
    "skeleton_from_header",
    "text_field",
]

PROTOCOL_VERSION = 1
#: The version of the batched frame message (``frames``): version 2 is version 1 and that message.
#: A sender writes 1 on every other message, so a version-1 receiver still reads them.
BATCH_VERSION = 2
#: Frames in one batched message at most, and the bytes of its positions.
MAX_BATCH = 1024
MAX_BATCH_BYTES = 16 << 20
#: Bounds a decoder enforces (see the module docstring): header bytes of a frame or end message, of a
#: skeleton message (ZeroMQ, or the joined OSC parts), names' length, ids and sequence numbers.
MAX_HEADER = 4096
MAX_SKELETON_HEADER = 1 << 20
MAX_NAME = 256
MAX_ID = 2**31 - 1
MAX_SEQ = 2**53
#: Skeletons being assembled from OSC parts at once (one per stream); a further one drops the oldest.
MAX_ASSEMBLING = 16
#: Largest OSC datagram we send: an Ethernet MTU (1500) less IP and UDP headers.
OSC_SAFE_DATAGRAM = 1472
#: The skeleton header's ``rotations`` value when its frames carry each joint's local rotation: a
#: unit quaternion (x, y, z, w), scalar last, in the skeleton's own right-handed axes, that turns
#: the joint's frame from its parent's (the root's: from the world's), so that a joint is at its
#: parent's position plus its parent's world rotation applied to its rest offset.
ROTATIONS = "local-xyzw"
#: How far from 1 a rotation's length may be (float32 quaternions written from unit float64 ones).
UNIT_TOLERANCE = 1e-3
F32 = np.dtype("<f4")


class ProtocolError(ValueError):
    """A message that does not follow the protocol; ``str()`` is one line."""


class SkeletonMessage(NamedTuple):
    stream: str
    instance: int
    skeleton_id: int
    fps: float
    unit: str
    metres_per_unit: float
    skeleton: Skeleton
    rotations: bool = False  # its frames carry local rotations (ROTATIONS)
    offsets_fixed: bool = True  # with rotations: every joint stays at its rest offset from its parent


class FrameMessage(NamedTuple):
    stream: str
    instance: int
    seq: int
    time: float
    skeleton_id: int
    positions: NDArray[np.float32]  # (J, 3)
    rotations: NDArray[np.float32] | None = None  # (J, 4) local unit quaternions, x y z w


class FramesMessage(NamedTuple):
    """``len(positions)`` consecutive frames of one stream: seq ``seq``, ``seq + 1``, ..., at times
    ``time + i / fps`` (s); ``fps`` nan where the transport does not carry it (OSC: the rate is the
    stream's skeleton's)."""

    stream: str
    instance: int
    seq: int
    time: float
    fps: float
    skeleton_id: int
    positions: NDArray[np.float32]  # (n, J, 3)
    rotations: NDArray[np.float32] | None = None  # (n, J, 4)


class EndMessage(NamedTuple):
    stream: str
    instance: int
    seq: int


#: What a decoder gives.
Message = SkeletonMessage | FrameMessage | FramesMessage | EndMessage
#: What a sans-IO decoder's feed gives: a message, or the error that says why a datagram was not
#: one, with its arrival time (perf_counter seconds).
Decoded = tuple[Message | ProtocolError, float]
#: Where a decoder or an adapter says what the user should know (one line, no newline).
Warn = Callable[[str], None]


def json_bytes(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def skeleton_header(
    stream: str,
    instance: int,
    skeleton: Skeleton,
    fps: float,
    unit: str,
    metres_per_unit: float,
    rotations: bool = False,
    offsets_fixed: bool = True,
) -> dict:
    """The skeleton message's header, with its content-derived ``skeleton_id``; ``rotations``: its
    frames will carry local rotations (the header says :data:`ROTATIONS`); ``offsets_fixed=False``:
    its joints' translations from their parents change (the header says ``offsets_fixed: false``),
    so positions are not the rotations applied to the rest offsets."""
    body = {
        "names": list(skeleton.names),
        "parents": [int(p) for p in skeleton.parents],
        "offsets": [[float(v) for v in row] for row in skeleton.offsets],
        "end_site": [bool(e) for e in skeleton.end_site],
        "unit": unit,
        "metres_per_unit": float(metres_per_unit),
    }
    skeleton_id = zlib.crc32(json_bytes(body)) & 0x7FFFFFFF
    header = {
        "v": PROTOCOL_VERSION,
        "type": "skeleton",
        "stream": stream,
        "instance": int(instance),
        "skeleton_id": skeleton_id,
        "fps": float(fps),
        **body,
    }
    if rotations:
        header["rotations"] = ROTATIONS
        if not offsets_fixed:
            header["offsets_fixed"] = False
    return header


# Decoding: every failure is a ProtocolError naming the field ------------------------------------


def int_field(h: dict, key: str, low: int, high: int) -> int:
    v = h.get(key)
    if type(v) is not int or not low <= v <= high:
        raise ProtocolError(f"{key} {shorten(v)}: expected a whole number from {low} to {high}")
    return v


def number_field(h: dict, key: str, low: float, high: float) -> float:
    v = h.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not low <= v <= high:  # nan compares False
        raise ProtocolError(f"{key} {shorten(v)}: expected a number from {low:g} to {high:g}")
    return float(v)


def text_field(h: dict, key: str, longest: int = MAX_NAME) -> str:
    v = h.get(key)
    if type(v) is not str or not 0 < len(v) <= longest:
        raise ProtocolError(f"{key} {shorten(v)}: expected a string of 1 to {longest} characters")
    return v


def shorten(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def skeleton_from_header(h: dict) -> SkeletonMessage:
    try:
        return _skeleton_fields(h)
    except ProtocolError as e:
        raise ProtocolError(f"bad skeleton message: {e}") from None


def _skeleton_fields(h: dict) -> SkeletonMessage:
    stream = text_field(h, "stream")
    instance, skeleton_id = int_field(h, "instance", 0, MAX_ID), int_field(h, "skeleton_id", 0, MAX_ID)
    fps = h.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool):
        raise ProtocolError(f"fps {shorten(fps)}: not a number")
    problem = fps_problem(fps)
    if problem:
        raise ProtocolError(problem)
    unit = text_field(h, "unit", 32)
    metres_per_unit = number_field(h, "metres_per_unit", 1e-9, 1e9)
    names, parents, offsets, end_site = (h.get(k) for k in ("names", "parents", "offsets", "end_site"))
    if type(names) is not list or not 0 < len(names) <= MAX_JOINTS:
        raise ProtocolError(f"names: expected a list of 1 to {MAX_JOINTS} joint names")
    j = len(names)
    if not all(type(n) is str and 0 < len(n) <= MAX_NAME for n in names) or len(set(names)) != j:
        raise ProtocolError(f"names: expected {j} different strings of 1 to {MAX_NAME} characters")
    if (
        type(parents) is not list
        or len(parents) != j
        or parents[0] != -1
        or not all(type(p) is int and 0 <= p < k for k, p in enumerate(parents[1:], 1))
    ):
        raise ProtocolError(f"parents: expected {j} indices, -1 first, then each before its joint")
    if (
        type(offsets) is not list
        or len(offsets) != j
        or not all(
            type(row) is list
            and len(row) == 3
            and all(type(v) in (int, float) and -MAX_VALUE <= v <= MAX_VALUE for v in row)
            for row in offsets
        )
    ):
        raise ProtocolError(f"offsets: expected {j} rows of 3 numbers, each finite and within +-{MAX_VALUE:g}")
    rest = np.array(offsets, dtype=np.float64)
    if type(end_site) is not list or len(end_site) != j or not all(type(e) is bool for e in end_site):
        raise ProtocolError(f"end_site: expected {j} booleans")
    rotations = h.get("rotations")
    if rotations is not None and rotations != ROTATIONS:
        raise ProtocolError(f"rotations {shorten(rotations)}: expected {ROTATIONS!r} (or no rotations key)")
    fixed = h.get("offsets_fixed", True)
    if type(fixed) is not bool:
        raise ProtocolError(f"offsets_fixed {shorten(fixed)}: expected true or false")
    skeleton = Skeleton(
        tuple(names), np.array(parents, dtype=np.intp), rest, tuple(() for _ in names), np.array(end_site, dtype=bool)
    )
    return SkeletonMessage(
        stream, instance, skeleton_id, float(fps), unit, metres_per_unit, skeleton, rotations is not None, fixed
    )


def frame_fields(h: dict) -> tuple[str, int, int, float, int, int]:
    """(stream, instance, seq, time, skeleton_id, joints) of a frame header."""
    return (
        text_field(h, "stream"),
        int_field(h, "instance", 0, MAX_ID),
        int_field(h, "seq", 0, MAX_SEQ),
        number_field(h, "time", 0.0, 1e300),
        int_field(h, "skeleton_id", 0, MAX_ID),
        int_field(h, "joints", 1, MAX_JOINTS),
    )


def frames_fields(h: dict) -> tuple[str, int, int, float, float, int, int, int]:
    """(stream, instance, seq, time, fps, skeleton_id, joints, count) of a batched frames header."""
    stream, instance, seq, time, skeleton_id, joints = frame_fields(h)
    count = int_field(h, "count", 1, MAX_BATCH)
    if seq + count - 1 > MAX_SEQ:
        raise ProtocolError(f"seq {seq} and count {count}: the last frame's seq passes {MAX_SEQ}")
    if 12 * joints * count > MAX_BATCH_BYTES:
        raise ProtocolError(f"{count} frames of {joints} joints: over {MAX_BATCH_BYTES} bytes of positions")
    if h.get("v") != BATCH_VERSION:
        raise ProtocolError(f"protocol version {shorten(h.get('v'))}: batched frames are version {BATCH_VERSION}")
    fps = h.get("fps")
    problem = fps_problem(fps)  # type: ignore[arg-type]
    if problem:
        raise ProtocolError(problem)
    return stream, instance, seq, time, float(fps), skeleton_id, joints, count  # type: ignore[arg-type]


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


decode_json = json.JSONDecoder(parse_constant=_refuse_constant).decode


def parse_header(part: bytes, limit: int = MAX_SKELETON_HEADER) -> dict:
    if len(part) > limit:
        raise ProtocolError(f"header of {len(part)} bytes, over the limit of {limit}")
    try:
        h = decode_json(bytes(part).decode())
    except UnicodeDecodeError:
        raise ProtocolError("header is not JSON (not UTF-8 text)") from None
    except ValueError as e:  # JSONDecodeError, NaN or Infinity, an integer of over 4300 digits
        raise ProtocolError(f"header is not JSON: {str(e)[:80]}") from None
    except RecursionError:
        raise ProtocolError("header is nested too deeply") from None
    if type(h) is not dict:
        raise ProtocolError("header is not a JSON object")
    v = h.get("v")
    if type(v) is not int or v not in (PROTOCOL_VERSION, BATCH_VERSION):
        raise ProtocolError(f"protocol version {shorten(v)}, expected {PROTOCOL_VERSION} or {BATCH_VERSION}")
    return h


BAD_POSITIONS = f"positions contain nan or inf, or values beyond +-{MAX_VALUE:g}"


def positions_from(payload: bytes, joints: int) -> NDArray[np.float32]:
    if len(payload) != 12 * joints:
        raise ProtocolError(f"payload of {len(payload)} bytes, expected {12 * joints} for {joints} joints")
    p = np.frombuffer(payload, dtype=F32).reshape(joints, 3)
    if not within_bounds(p[None])[0]:
        raise ProtocolError(BAD_POSITIONS)
    return p


def block_from(payload: bytes, count: int, joints: int) -> NDArray[np.float32]:
    """Positions (count, J, 3) of a batched message; every frame finite and within bounds."""
    if len(payload) != 12 * joints * count:
        raise ProtocolError(
            f"payload of {len(payload)} bytes, expected {12 * joints * count} for {count} frames of {joints} joints"
        )
    p = np.frombuffer(payload, dtype=F32).reshape(count, joints, 3)
    bad = np.flatnonzero(~within_bounds(p))
    if len(bad):
        raise ProtocolError(f"frame {int(bad[0])} of {count}: {BAD_POSITIONS}")
    return p


_ONES4 = np.ones(4)


def off_unit(q: NDArray) -> tuple[NDArray, NDArray[np.bool_]]:
    """Squared lengths of quaternions (n, J, 4), in float64, and which are not of unit length (or
    not finite). The squares summed by a product with ones: 6 us for 64 frames of 38 joints, where
    einsum took 14."""
    squares = q.astype(np.float64)
    squares *= squares
    length = squares @ _ONES4
    return length, ~(np.abs(length - 1.0) <= 2 * UNIT_TOLERANCE)  # nan compares False


def rotations_from(payload: bytes, joints: int, count: int | None = None) -> NDArray[np.float32]:
    """Local rotations (J, 4), or (count, J, 4) for a batch: finite unit quaternions."""
    n = 1 if count is None else count
    if len(payload) != 16 * joints * n:
        raise ProtocolError(f"rotations of {len(payload)} bytes, expected {16 * joints * n} for {n} x {joints} joints")
    q = np.frombuffer(payload, dtype=F32).reshape(n, joints, 4)
    length, bad = off_unit(q)
    if bad.any():
        f, j = (int(i[0]) for i in np.nonzero(bad))
        where = f"joint {j}" if count is None else f"frame {f} of {count}, joint {j}"
        raise ProtocolError(f"rotations: {where} is not a unit quaternion (length {np.sqrt(length[f, j]):.4g})")
    return q[0] if count is None else q
