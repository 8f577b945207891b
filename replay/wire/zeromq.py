"""The wire protocol over ZeroMQ: multipart ``[topic, JSON header, payload]`` messages, pure
encode and decode (no sockets).

====================== ======================================== =====================
topic                  header (UTF-8 JSON object)               payload
====================== ======================================== =====================
mocap.skeleton.<s>     v, type, stream, instance, skeleton_id,  none
                       fps, unit, metres_per_unit, names,
                       parents, offsets, end_site
mocap.frame.<s>        v, type, stream, instance, seq, time,    float32 little-endian
                       fps, skeleton_id, joints                 positions (J, 3)
mocap.frame.<s>        v (2), type ``frames``, stream,          float32 little-endian
                       instance, seq, count, time, fps,         positions (count, J, 3)
                       skeleton_id, joints
mocap.end.<s>          v, type, stream, instance, seq           none
====================== ======================================== =====================

The second frame form, ``frames``, carries ``count`` consecutive frames of one stream (seq ``seq``
to ``seq + count - 1``, frame i at ``time + i / fps``) under one header: a sender that has several
frames at once (ahead of its pace, or after a stall) sends them so, and a receiver decodes them
as one block. It is the one message of protocol version 2; the others keep version 1.

Topics are dot-separated so prefixes filter (``mocap.`` for all motion, ``mocap.frame.walk`` for
one stream's frames). ``instance`` is a random 31-bit id drawn at every replay start; ``seq``
counts frames from 0 within an instance; ``time`` is ``seq / fps`` seconds; ``skeleton_id`` is a
31-bit hash of the skeleton message's content. A sender re-sends the skeleton at least once a
second, so a late subscriber syncs within a second. Nothing is pickled: JSON and raw float32 only.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from replay.limits import within_bounds
from replay.wire.messages import (
    BAD_POSITIONS,
    BATCH_VERSION,
    F32,
    MAX_BATCH,
    MAX_HEADER,
    MAX_ID,
    MAX_SEQ,
    MAX_SKELETON_HEADER,
    PROTOCOL_VERSION,
    EndMessage,
    FrameMessage,
    FramesMessage,
    ProtocolError,
    SkeletonMessage,
    block_from,
    decode_json,
    frame_fields,
    frames_fields,
    int_field,
    json_bytes,
    off_unit,
    parse_header,
    positions_from,
    rotations_from,
    shorten,
    skeleton_from_header,
    text_field,
)

__all__ = [
    "decode_zmq",
    "decode_zmq_many",
    "encode_end",
    "encode_frame",
    "encode_frames",
    "encode_skeleton",
    "frames_in",
]


def encode_skeleton(header: dict) -> list[bytes]:
    """ZeroMQ parts of a skeleton message from :func:`skeleton_header`."""
    return [f"mocap.skeleton.{header['stream']}".encode(), json_bytes(header)]


def encode_frame(
    stream: str,
    instance: int,
    seq: int,
    fps: float,
    skeleton_id: int,
    positions: NDArray,
    rotations: NDArray | None = None,
) -> list[bytes]:
    """ZeroMQ parts of one frame; ``positions`` (J, 3) go out as float32, and ``rotations`` (J, 4),
    local unit quaternions, as a fourth part when given."""
    return _frame_parts(stream, instance, seq, fps, skeleton_id, positions, rotations, None)


def encode_frames(
    stream: str,
    instance: int,
    seq: int,
    fps: float,
    skeleton_id: int,
    positions: NDArray,
    rotations: NDArray | None = None,
) -> list[bytes]:
    """ZeroMQ parts of ``len(positions)`` consecutive frames from ``seq`` (positions (n, J, 3), as float32;
    ``rotations`` (n, J, 4) when given) in one message; n at most :data:`~replay.wire.messages.MAX_BATCH`."""
    return _frame_parts(stream, instance, seq, fps, skeleton_id, positions, rotations, len(positions))


def _frame_parts(stream, instance, seq, fps, skeleton_id, positions, rotations, count: int | None) -> list[bytes]:
    """A ``frame`` message (``count`` None) or a ``frames`` message of ``count`` frames: topic, header
    (a batch's ``count`` after its ``seq``), positions and, when given, rotations."""
    p = np.ascontiguousarray(positions, dtype=F32)
    header: dict = {
        "v": PROTOCOL_VERSION if count is None else BATCH_VERSION,
        "type": "frame" if count is None else "frames",
        "stream": stream,
        "instance": int(instance),
        "seq": int(seq),
    }
    if count is not None:
        header["count"] = int(count)
    header |= {"time": seq / fps, "fps": float(fps), "skeleton_id": int(skeleton_id), "joints": int(p.shape[-2])}
    parts = [f"mocap.frame.{stream}".encode()]
    if rotations is None:
        return [*parts, json_bytes(header), p.tobytes()]
    header["rotations"] = True
    return [*parts, json_bytes(header), p.tobytes(), np.ascontiguousarray(rotations, dtype=F32).tobytes()]


def encode_end(stream: str, instance: int, seq: int) -> list[bytes]:
    """ZeroMQ parts of an end-of-stream message (``seq`` is the last frame's)."""
    header = {"v": PROTOCOL_VERSION, "type": "end", "stream": stream, "instance": int(instance), "seq": int(seq)}
    return [f"mocap.end.{stream}".encode(), json_bytes(header)]


_TOPIC_PREFIX = {
    "frame": b"mocap.frame.",
    "frames": b"mocap.frame.",
    "skeleton": b"mocap.skeleton.",
    "end": b"mocap.end.",
}


def decode_zmq(parts: list[bytes]) -> SkeletonMessage | FrameMessage | FramesMessage | EndMessage:
    """Decode one ZeroMQ message; :class:`ProtocolError` says what is wrong."""
    if not 2 <= len(parts) <= 4:
        raise ProtocolError(
            f"{len(parts)} message part(s), expected a topic, a header and for frames a payload (and rotations)"
        )
    topic = bytes(parts[0])
    kind_hint = topic[:15]
    h = parse_header(parts[1], MAX_SKELETON_HEADER if kind_hint.startswith(b"mocap.skeleton.") else MAX_HEADER)
    kind = h.get("type")
    if type(kind) is not str or kind not in _TOPIC_PREFIX:
        raise ProtocolError(f"unknown message type {shorten(kind)}")
    if not topic.startswith(_TOPIC_PREFIX[kind]):
        raise ProtocolError(f"topic {topic[:60]!r} does not match message type {kind!r}")
    if kind == "skeleton":
        return skeleton_from_header(h)
    if kind == "end":
        try:
            return EndMessage(
                text_field(h, "stream"), int_field(h, "instance", 0, MAX_ID), int_field(h, "seq", 0, MAX_SEQ)
            )
        except ProtocolError as e:
            raise ProtocolError(f"bad end header: {e}") from None
    with_rotations = h.get("rotations", False)
    if with_rotations is not True and with_rotations is not False:
        raise ProtocolError(f"rotations {shorten(with_rotations)}: expected true or false")
    if len(parts) != 3 + with_rotations:
        expected = "4 (the header says rotations follow)" if with_rotations else "3"
        raise ProtocolError(f"frame has {len(parts)} parts, expected {expected}")
    if kind == "frames":
        try:
            stream, instance, seq, time, fps, skeleton_id, joints, count = frames_fields(h)
        except ProtocolError as e:
            raise ProtocolError(f"bad frames header: {e}") from None
        q = rotations_from(parts[3], joints, count) if with_rotations else None
        return FramesMessage(stream, instance, seq, time, fps, skeleton_id, block_from(parts[2], count, joints), q)
    try:
        stream, instance, seq, time, skeleton_id, joints = frame_fields(h)
    except ProtocolError as e:
        raise ProtocolError(f"bad frame header: {e}") from None
    q = rotations_from(parts[3], joints) if with_rotations else None
    return FrameMessage(stream, instance, seq, time, skeleton_id, positions_from(parts[2], joints), q)


#: How encode_frames' header starts: such a message is one block already, decoded alone (another
#: sender's batch is too, after the run it was put in fails to decode together).
_BATCHED = b'{"v":2,"'


def decode_zmq_many(messages: list[list[bytes]]) -> list:
    """Decode many ZeroMQ messages; each result is a message or the :class:`ProtocolError`
    that message raised. Runs of frames are decoded together: one JSON parse for
    all their headers and one buffer for all their positions, which takes a
    frame from about 10 µs to 2 µs here; anything unusual in a run sends it
    back through :func:`decode_zmq`, which names the problem."""
    out: list = [None] * len(messages)
    run: list[int] = []

    def one(i: int) -> None:
        try:
            out[i] = decode_zmq(messages[i])
        except ProtocolError as e:
            out[i] = e

    def flush_run() -> None:
        if len(run) < 2 or not _frames_together(messages, run, out):
            for i in run:
                one(i)
        run.clear()

    for i, parts in enumerate(messages):
        if (
            len(parts) in (3, 4)
            and bytes(parts[0]).startswith(b"mocap.frame.")
            and len(parts[1]) <= MAX_HEADER
            and not bytes(parts[1][:8]) == _BATCHED  # a batch is one block already: decoded alone
        ):
            run.append(i)
        else:
            flush_run()
            one(i)
    flush_run()
    return out


def _frames_together(messages: list, run: list[int], out: list) -> bool:
    """Decode a run of frames at once; False (nothing written) if any of them is unusual."""
    try:
        headers = decode_json("[" + ",".join(bytes(messages[i][1]).decode() for i in run) + "]")
    except (UnicodeDecodeError, ValueError, RecursionError):
        return False
    if len(headers) != len(run):
        return False
    with_rotations = len(messages[run[0]]) == 4
    fields = []
    for i, h in zip(run, headers):
        if type(h) is not dict or h.get("v") != PROTOCOL_VERSION or h.get("type") != "frame":
            return False
        if len(messages[i]) != 3 + with_rotations or h.get("rotations", False) is not with_rotations:
            return False
        try:
            fields.append(frame_fields(h))
        except ProtocolError:
            return False
    joints = fields[0][5]
    if any(f[5] != joints for f in fields):
        return False
    payload = b"".join(bytes(messages[i][2]) for i in run)
    if len(payload) != 12 * joints * len(run) or any(len(messages[i][2]) != 12 * joints for i in run):
        return False
    positions = np.frombuffer(payload, dtype=F32).reshape(len(run), joints, 3)
    ok = within_bounds(positions)
    q: NDArray | list = [None] * len(run)
    if with_rotations:
        block = b"".join(bytes(messages[i][3]) for i in run)
        if len(block) != 16 * joints * len(run) or any(len(messages[i][3]) != 16 * joints for i in run):
            return False
        q = np.frombuffer(block, dtype=F32).reshape(len(run), joints, 4)
        if off_unit(q)[1].any():
            return False  # one by one: each bad frame's own error
    for k, (i, (stream, instance, seq, time, skeleton_id, _)) in enumerate(zip(run, fields)):
        out[i] = (
            FrameMessage(stream, instance, seq, time, skeleton_id, positions[k], q[k])
            if ok[k]
            else ProtocolError(BAD_POSITIONS)
        )
    return True


def frames_in(parts: list) -> int:
    """How many frames a message holds, without checking it (for counting what was left unread): 0
    for a skeleton or an end, a batch's count, 1 for any other frame message."""
    if not bytes(memoryview(parts[0])[:12]) == b"mocap.frame.":
        return 0
    if len(parts) >= 3 and bytes(memoryview(parts[1])[:8]) == _BATCHED:
        try:
            count = decode_json(bytes(memoryview(parts[1])).decode()).get("count")
        except (UnicodeDecodeError, ValueError, RecursionError, AttributeError):
            return 1
        return count if type(count) is int and 1 <= count <= MAX_BATCH else 1
    return 1
