"""The wire protocol, version 1: pure encode and decode, no sockets.

ZeroMQ (PUB/SUB) messages are multipart, ``[topic, JSON header, payload]``;
topics are dot-separated so prefixes filter (``mocap.`` for all motion,
``keyframe.`` for all events, ``mocap.frame.walk`` for one stream's frames):

====================== ======================================== =====================
topic                  header (UTF-8 JSON object)               payload
====================== ======================================== =====================
mocap.skeleton.<s>     v, type, stream, instance, skeleton_id,  none
                       fps, unit, metres_per_unit, names,
                       parents, offsets, end_site
mocap.frame.<s>        v, type, stream, instance, seq, time,    float32 little-endian
                       fps, skeleton_id, joints                 positions (J, 3)
mocap.end.<s>          v, type, stream, instance, seq           none
keyframe.<s>           the event (see ``stream.processor``)     none
====================== ======================================== =====================

``instance`` is a random 31-bit id drawn at every replay start; ``seq``
counts frames from 0 within an instance; ``time`` is ``seq / fps`` seconds;
``skeleton_id`` is a 31-bit hash of the skeleton message's content. A sender
re-sends the skeleton at least once a second, so a late subscriber syncs
within a second. Nothing is pickled: JSON and raw float32 only.

OSC over UDP carries the same content in plain OSC types:

- ``/mocap/skeleton`` ``s i i i i s``: stream, instance, skeleton_id, part,
  parts, a piece of the skeleton header's JSON. A skeleton is cut into as
  many parts as needed to keep every datagram within :data:`OSC_SAFE_DATAGRAM`
  bytes (no IP fragmentation on an Ethernet LAN); the receiver joins the
  parts of one (instance, skeleton_id) and, if one is lost, waits for the
  next re-send.
- ``/mocap/frame`` ``s i f b i i``: stream, seq, time, blob of float32 (J, 3)
  little-endian, instance, skeleton_id. A frame of J joints takes
  ``12 J + 52`` bytes plus the stream name: 31 joints fit in 480 bytes; more
  than 118 joints would exceed the safe size and are refused.
- ``/mocap/end`` ``s i i``: stream, instance, seq.
- ``/keyframe`` ``s i f i f``: stream, frame (seq), time, cluster, score, so
  Max, Pd or TouchDesigner can use events without decoding anything.
"""

from __future__ import annotations

import json
import math
import zlib
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .skeleton import Skeleton

__all__ = [
    "OSC_SAFE_DATAGRAM",
    "PROTOCOL_VERSION",
    "EndMessage",
    "FrameMessage",
    "ProtocolError",
    "SkeletonAssembler",
    "SkeletonMessage",
    "decode_osc",
    "decode_zmq",
    "decode_zmq_many",
    "encode_end",
    "encode_event",
    "encode_frame",
    "encode_skeleton",
    "event_osc",
    "end_osc",
    "frame_osc",
    "skeleton_header",
    "skeleton_osc",
]

PROTOCOL_VERSION = 1
#: Largest OSC datagram we send: an Ethernet MTU (1500) less IP and UDP headers.
OSC_SAFE_DATAGRAM = 1472
_F32 = np.dtype("<f4")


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


class FrameMessage(NamedTuple):
    stream: str
    instance: int
    seq: int
    time: float
    skeleton_id: int
    positions: NDArray[np.float32]  # (J, 3)


class EndMessage(NamedTuple):
    stream: str
    instance: int
    seq: int


def _json(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def skeleton_header(stream: str, instance: int, skeleton: Skeleton, fps: float, unit: str, metres_per_unit: float) -> dict:
    """The skeleton message's header, with its content-derived ``skeleton_id``."""
    body = {
        "names": list(skeleton.names),
        "parents": [int(p) for p in skeleton.parents],
        "offsets": [[float(v) for v in row] for row in skeleton.offsets],
        "end_site": [bool(e) for e in skeleton.end_site],
        "unit": unit,
        "metres_per_unit": float(metres_per_unit),
    }
    skeleton_id = zlib.crc32(_json(body)) & 0x7FFFFFFF
    return {"v": PROTOCOL_VERSION, "type": "skeleton", "stream": stream, "instance": int(instance),
            "skeleton_id": skeleton_id, "fps": float(fps), **body}


def encode_skeleton(header: dict) -> list[bytes]:
    """ZeroMQ parts of a skeleton message from :func:`skeleton_header`."""
    return [f"mocap.skeleton.{header['stream']}".encode(), _json(header)]


def encode_frame(stream: str, instance: int, seq: int, fps: float, skeleton_id: int, positions: NDArray) -> list[bytes]:
    """ZeroMQ parts of one frame; ``positions`` (J, 3) go out as float32."""
    p = np.ascontiguousarray(positions, dtype=_F32)
    header = {"v": PROTOCOL_VERSION, "type": "frame", "stream": stream, "instance": int(instance), "seq": int(seq),
              "time": seq / fps, "fps": float(fps), "skeleton_id": int(skeleton_id), "joints": int(p.shape[0])}
    return [f"mocap.frame.{stream}".encode(), _json(header), p.tobytes()]


def encode_end(stream: str, instance: int, seq: int) -> list[bytes]:
    """ZeroMQ parts of an end-of-stream message (``seq`` is the last frame's)."""
    header = {"v": PROTOCOL_VERSION, "type": "end", "stream": stream, "instance": int(instance), "seq": int(seq)}
    return [f"mocap.end.{stream}".encode(), _json(header)]


def encode_event(event: dict) -> list[bytes]:
    """ZeroMQ parts of a keyframe event."""
    return [f"keyframe.{event['stream']}".encode(), _json(event)]


def _skeleton_from_header(h: dict) -> SkeletonMessage:
    try:
        names = h["names"]
        skeleton = Skeleton(
            tuple(str(n) for n in names),
            np.array(h["parents"], dtype=np.intp),
            np.array(h["offsets"], dtype=np.float64).reshape(len(names), 3),
            tuple(() for _ in names),
            np.array(h["end_site"], dtype=bool),
        )
        msg = SkeletonMessage(str(h["stream"]), int(h["instance"]), int(h["skeleton_id"]), float(h["fps"]),
                              str(h["unit"]), float(h["metres_per_unit"]), skeleton)
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError(f"bad skeleton message: {e}") from None
    if not (np.isfinite(msg.fps) and msg.fps > 0):
        raise ProtocolError(f"bad skeleton message: fps {msg.fps}")
    return msg


_DECODE = json.JSONDecoder().decode


def _header(part: bytes) -> dict:
    try:
        h = _DECODE(part.decode() if isinstance(part, (bytes, bytearray)) else bytes(part).decode())
    except (UnicodeDecodeError, ValueError):
        raise ProtocolError("header is not JSON") from None
    if not isinstance(h, dict):
        raise ProtocolError("header is not a JSON object")
    if h.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {h.get('v')!r}, expected {PROTOCOL_VERSION}")
    return h


_TOPIC_PREFIX = {"frame": b"mocap.frame.", "skeleton": b"mocap.skeleton.", "end": b"mocap.end."}


def decode_zmq(parts: list[bytes]) -> SkeletonMessage | FrameMessage | EndMessage:
    """Decode one ZeroMQ message; :class:`ProtocolError` says what is wrong."""
    if len(parts) < 2:
        raise ProtocolError(f"{len(parts)} message part(s), expected a topic and a header")
    topic = bytes(parts[0])
    h = _header(parts[1])
    kind = h.get("type")
    if not topic.startswith(_TOPIC_PREFIX.get(kind, b"\0")):
        raise ProtocolError(f"topic {topic[:60]!r} does not match message type {kind!r}")
    if kind == "skeleton":
        return _skeleton_from_header(h)
    try:
        stream, instance, seq = str(h["stream"]), int(h["instance"]), int(h["seq"])
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError(f"bad {kind} header: {e}") from None
    if kind == "end":
        return EndMessage(stream, instance, seq)
    if kind != "frame":
        raise ProtocolError(f"unknown message type {kind!r}")
    if len(parts) != 3:
        raise ProtocolError(f"frame has {len(parts)} parts, expected 3")
    try:
        joints, skeleton_id, time = int(h["joints"]), int(h["skeleton_id"]), float(h["time"])
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError(f"bad frame header: {e}") from None
    return FrameMessage(stream, instance, seq, time, skeleton_id, _positions(parts[2], joints))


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
        if len(run) > 1 and _frames_together(messages, run, out):
            pass
        else:
            for i in run:
                one(i)
        run.clear()

    for i, parts in enumerate(messages):
        if len(parts) == 3 and bytes(parts[0]).startswith(b"mocap.frame."):
            run.append(i)
        else:
            flush_run()
            one(i)
    flush_run()
    return out


def _frames_together(messages: list, run: list[int], out: list) -> bool:
    try:
        headers = _DECODE("[" + ",".join(bytes(messages[i][1]).decode() for i in run) + "]")
        first = headers[0]
        joints = first["joints"]
        if not all(type(h) is dict and h.get("v") == PROTOCOL_VERSION and h.get("type") == "frame"
                   and h.get("joints") == joints for h in headers):
            return False
        payload = b"".join(bytes(messages[i][2]) for i in run)
        if not isinstance(joints, int) or len(payload) != 12 * joints * len(run) or joints <= 0:
            return False
        positions = np.frombuffer(payload, dtype=_F32).reshape(len(run), joints, 3)
        finite = np.isfinite(positions.sum(axis=(1, 2), dtype=np.float64))
        for k, (i, h) in enumerate(zip(run, headers)):
            if not finite[k]:
                out[i] = ProtocolError("positions contain nan or inf")
                continue
            out[i] = FrameMessage(str(h["stream"]), int(h["instance"]), int(h["seq"]), float(h["time"]),
                                  int(h["skeleton_id"]), positions[k])
        return True
    except (UnicodeDecodeError, ValueError, KeyError, TypeError, IndexError):
        return False


def _positions(payload: bytes, joints: int) -> NDArray[np.float32]:
    if len(payload) != 12 * joints:
        raise ProtocolError(f"payload of {len(payload)} bytes, expected {12 * joints} for {joints} joints")
    p = np.frombuffer(payload, dtype=_F32).reshape(joints, 3)
    if not math.isfinite(p.sum(dtype=np.float64)):  # one reduction: nan and inf propagate into the sum
        raise ProtocolError("positions contain nan or inf")
    return p


# OSC ----------------------------------------------------------------------------------------


def _osc(address: str, args: list[tuple[str, object]]) -> bytes:
    from pythonosc.osc_message_builder import OscMessageBuilder

    b = OscMessageBuilder(address)
    for typ, value in args:
        b.add_arg(value, typ)
    return b.build().dgram


def skeleton_osc(header: dict, limit: int = OSC_SAFE_DATAGRAM) -> list[bytes]:
    """Datagrams of a skeleton: its JSON in as many parts as keep each within ``limit`` bytes."""
    text = json.dumps(header, separators=(",", ":"))
    stream = header["stream"]
    overhead = len(_osc("/mocap/skeleton", [("s", stream), ("i", 0), ("i", 0), ("i", 0), ("i", 0), ("s", "")]))
    room = limit - overhead - 4  # an OSC string is padded to 4 bytes, with at least one NUL
    if room < 64:
        raise ValueError(f"stream name {stream!r} leaves no room in a {limit}-byte datagram")
    pieces = [text[i : i + room] for i in range(0, len(text), room)]
    return [
        _osc("/mocap/skeleton", [("s", stream), ("i", header["instance"]), ("i", header["skeleton_id"]),
                                 ("i", k), ("i", len(pieces)), ("s", piece)])
        for k, piece in enumerate(pieces)
    ]


def frame_osc(stream: str, instance: int, seq: int, fps: float, skeleton_id: int, positions: NDArray) -> bytes:
    """The datagram of one frame."""
    blob = np.ascontiguousarray(positions, dtype=_F32).tobytes()
    dgram = _osc("/mocap/frame", [("s", stream), ("i", int(seq)), ("f", seq / fps), ("b", blob),
                                  ("i", int(instance)), ("i", int(skeleton_id))])
    if len(dgram) > OSC_SAFE_DATAGRAM:
        raise ValueError(f"a frame of {len(positions)} joints takes {len(dgram)} bytes, over {OSC_SAFE_DATAGRAM}")
    return dgram


def end_osc(stream: str, instance: int, seq: int) -> bytes:
    return _osc("/mocap/end", [("s", stream), ("i", int(instance)), ("i", int(seq))])


def event_osc(event: dict) -> bytes:
    """``/keyframe`` with plain typed arguments: stream, frame, time, cluster, score."""
    score = event.get("score")
    return _osc("/keyframe", [("s", event["stream"]), ("i", int(event["seq"])), ("f", float(event["time"])),
                              ("i", int(event["cluster"])), ("f", float("nan") if score is None else float(score))])


class SkeletonAssembler:
    """Joins ``/mocap/skeleton`` parts; keeps only the newest (instance, id) per stream."""

    def __init__(self) -> None:
        self._parts: dict[str, tuple[tuple[int, int], dict[int, str], int]] = {}

    def add(self, stream: str, instance: int, skeleton_id: int, part: int, parts: int, text: str) -> SkeletonMessage | None:
        if not 0 <= part < parts <= 1024:
            raise ProtocolError(f"skeleton part {part} of {parts}")
        key = (instance, skeleton_id)
        held = self._parts.get(stream)
        if held is None or held[0] != key or held[2] != parts:
            held = (key, {}, parts)
            self._parts[stream] = held
        held[1][part] = text
        if len(held[1]) < parts:
            return None
        del self._parts[stream]
        joined = "".join(held[1][k] for k in range(parts))
        h = _header(joined.encode())
        if h.get("type") != "skeleton":
            raise ProtocolError("skeleton parts do not join into a skeleton message")
        return _skeleton_from_header(h)


def decode_osc(dgram: bytes, assembler: SkeletonAssembler) -> SkeletonMessage | FrameMessage | EndMessage | None:
    """Decode one OSC datagram (None: a skeleton part, waiting for the others)."""
    from pythonosc.osc_message import OscMessage, ParseError

    try:
        msg = OscMessage(dgram)
        address, args = msg.address, list(msg.params)
    except (ParseError, IndexError, ValueError, TypeError, UnicodeDecodeError) as e:
        raise ProtocolError(f"not an OSC message: {e}") from None
    types = "".join("s" if isinstance(a, str) else "b" if isinstance(a, bytes) else "f" if isinstance(a, float)
                    else "i" if isinstance(a, int) else "?" for a in args)
    if address == "/mocap/frame" and types == "sifbii":
        stream, seq, time, blob, instance, skeleton_id = args
        if len(blob) % 12:
            raise ProtocolError(f"frame blob of {len(blob)} bytes is not a whole number of joints")
        return FrameMessage(stream, instance, seq, float(time), skeleton_id, _positions(blob, len(blob) // 12))
    if address == "/mocap/skeleton" and types == "siiiis":
        return assembler.add(*args)
    if address == "/mocap/end" and types == "sii":
        return EndMessage(args[0], args[1], args[2])
    raise ProtocolError(f"unexpected OSC message {address} ,{types}")
