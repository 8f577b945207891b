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
keyframe.<s>           the event (see ``stream.live.processor``)     none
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
import zlib
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_JOINTS, MAX_VALUE, fps_problem, within_bounds
from replay.skeleton import Skeleton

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
    "encode_frame",
    "encode_skeleton",
    "end_osc",
    "frame_osc",
    "skeleton_header",
    "skeleton_osc",
]

PROTOCOL_VERSION = 1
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


def skeleton_header(
    stream: str, instance: int, skeleton: Skeleton, fps: float, unit: str, metres_per_unit: float
) -> dict:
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
    return {
        "v": PROTOCOL_VERSION,
        "type": "skeleton",
        "stream": stream,
        "instance": int(instance),
        "skeleton_id": skeleton_id,
        "fps": float(fps),
        **body,
    }


def encode_skeleton(header: dict) -> list[bytes]:
    """ZeroMQ parts of a skeleton message from :func:`skeleton_header`."""
    return [f"mocap.skeleton.{header['stream']}".encode(), _json(header)]


def encode_frame(stream: str, instance: int, seq: int, fps: float, skeleton_id: int, positions: NDArray) -> list[bytes]:
    """ZeroMQ parts of one frame; ``positions`` (J, 3) go out as float32."""
    p = np.ascontiguousarray(positions, dtype=_F32)
    header = {
        "v": PROTOCOL_VERSION,
        "type": "frame",
        "stream": stream,
        "instance": int(instance),
        "seq": int(seq),
        "time": seq / fps,
        "fps": float(fps),
        "skeleton_id": int(skeleton_id),
        "joints": int(p.shape[0]),
    }
    return [f"mocap.frame.{stream}".encode(), _json(header), p.tobytes()]


def encode_end(stream: str, instance: int, seq: int) -> list[bytes]:
    """ZeroMQ parts of an end-of-stream message (``seq`` is the last frame's)."""
    header = {"v": PROTOCOL_VERSION, "type": "end", "stream": stream, "instance": int(instance), "seq": int(seq)}
    return [f"mocap.end.{stream}".encode(), _json(header)]


# Decoding: every failure is a ProtocolError naming the field ------------------------------------


def _int(h: dict, key: str, low: int, high: int) -> int:
    v = h.get(key)
    if type(v) is not int or not low <= v <= high:
        raise ProtocolError(f"{key} {_short(v)}: expected a whole number from {low} to {high}")
    return v


def _number(h: dict, key: str, low: float, high: float) -> float:
    v = h.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not low <= v <= high:  # nan compares False
        raise ProtocolError(f"{key} {_short(v)}: expected a number from {low:g} to {high:g}")
    return float(v)


def _text(h: dict, key: str, longest: int = MAX_NAME) -> str:
    v = h.get(key)
    if type(v) is not str or not 0 < len(v) <= longest:
        raise ProtocolError(f"{key} {_short(v)}: expected a string of 1 to {longest} characters")
    return v


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _skeleton_from_header(h: dict) -> SkeletonMessage:
    try:
        return _skeleton_fields(h)
    except ProtocolError as e:
        raise ProtocolError(f"bad skeleton message: {e}") from None


def _skeleton_fields(h: dict) -> SkeletonMessage:
    stream = _text(h, "stream")
    instance, skeleton_id = _int(h, "instance", 0, MAX_ID), _int(h, "skeleton_id", 0, MAX_ID)
    fps = h.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool):
        raise ProtocolError(f"fps {_short(fps)}: not a number")
    problem = fps_problem(fps)
    if problem:
        raise ProtocolError(problem)
    unit = _text(h, "unit", 32)
    metres_per_unit = _number(h, "metres_per_unit", 1e-9, 1e9)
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
    skeleton = Skeleton(
        tuple(names), np.array(parents, dtype=np.intp), rest, tuple(() for _ in names), np.array(end_site, dtype=bool)
    )
    return SkeletonMessage(stream, instance, skeleton_id, float(fps), unit, metres_per_unit, skeleton)


def _frame_fields(h: dict) -> tuple[str, int, int, float, int, int]:
    """(stream, instance, seq, time, skeleton_id, joints) of a frame header."""
    return (
        _text(h, "stream"),
        _int(h, "instance", 0, MAX_ID),
        _int(h, "seq", 0, MAX_SEQ),
        _number(h, "time", 0.0, 1e300),
        _int(h, "skeleton_id", 0, MAX_ID),
        _int(h, "joints", 1, MAX_JOINTS),
    )


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


_DECODE = json.JSONDecoder(parse_constant=_refuse_constant).decode


def _header(part: bytes, limit: int = MAX_SKELETON_HEADER) -> dict:
    if len(part) > limit:
        raise ProtocolError(f"header of {len(part)} bytes, over the limit of {limit}")
    try:
        h = _DECODE(bytes(part).decode())
    except UnicodeDecodeError:
        raise ProtocolError("header is not JSON (not UTF-8 text)") from None
    except ValueError as e:  # JSONDecodeError, NaN or Infinity, an integer of over 4300 digits
        raise ProtocolError(f"header is not JSON: {str(e)[:80]}") from None
    except RecursionError:
        raise ProtocolError("header is nested too deeply") from None
    if type(h) is not dict:
        raise ProtocolError("header is not a JSON object")
    if h.get("v") != PROTOCOL_VERSION or type(h.get("v")) is not int:
        raise ProtocolError(f"protocol version {_short(h.get('v'))}, expected {PROTOCOL_VERSION}")
    return h


_TOPIC_PREFIX = {"frame": b"mocap.frame.", "skeleton": b"mocap.skeleton.", "end": b"mocap.end."}


def decode_zmq(parts: list[bytes]) -> SkeletonMessage | FrameMessage | EndMessage:
    """Decode one ZeroMQ message; :class:`ProtocolError` says what is wrong."""
    if not 2 <= len(parts) <= 3:
        raise ProtocolError(f"{len(parts)} message part(s), expected a topic, a header and for frames a payload")
    topic = bytes(parts[0])
    kind_hint = topic[:15]
    h = _header(parts[1], MAX_SKELETON_HEADER if kind_hint.startswith(b"mocap.skeleton.") else MAX_HEADER)
    kind = h.get("type")
    if type(kind) is not str or kind not in _TOPIC_PREFIX:
        raise ProtocolError(f"unknown message type {_short(kind)}")
    if not topic.startswith(_TOPIC_PREFIX[kind]):
        raise ProtocolError(f"topic {topic[:60]!r} does not match message type {kind!r}")
    if kind == "skeleton":
        return _skeleton_from_header(h)
    if kind == "end":
        try:
            return EndMessage(_text(h, "stream"), _int(h, "instance", 0, MAX_ID), _int(h, "seq", 0, MAX_SEQ))
        except ProtocolError as e:
            raise ProtocolError(f"bad end header: {e}") from None
    if len(parts) != 3:
        raise ProtocolError(f"frame has {len(parts)} parts, expected 3")
    try:
        stream, instance, seq, time, skeleton_id, joints = _frame_fields(h)
    except ProtocolError as e:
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
        if len(run) < 2 or not _frames_together(messages, run, out):
            for i in run:
                one(i)
        run.clear()

    for i, parts in enumerate(messages):
        if len(parts) == 3 and bytes(parts[0]).startswith(b"mocap.frame.") and len(parts[1]) <= MAX_HEADER:
            run.append(i)
        else:
            flush_run()
            one(i)
    flush_run()
    return out


def _frames_together(messages: list, run: list[int], out: list) -> bool:
    """Decode a run of frames at once; False (nothing written) if any of them is unusual."""
    try:
        headers = _DECODE("[" + ",".join(bytes(messages[i][1]).decode() for i in run) + "]")
    except (UnicodeDecodeError, ValueError, RecursionError):
        return False
    if len(headers) != len(run):
        return False
    fields = []
    for h in headers:
        if type(h) is not dict or h.get("v") != PROTOCOL_VERSION or h.get("type") != "frame":
            return False
        try:
            fields.append(_frame_fields(h))
        except ProtocolError:
            return False
    joints = fields[0][5]
    if any(f[5] != joints for f in fields):
        return False
    payload = b"".join(bytes(messages[i][2]) for i in run)
    if len(payload) != 12 * joints * len(run) or any(len(messages[i][2]) != 12 * joints for i in run):
        return False
    positions = np.frombuffer(payload, dtype=_F32).reshape(len(run), joints, 3)
    ok = within_bounds(positions)
    for k, (i, (stream, instance, seq, time, skeleton_id, _)) in enumerate(zip(run, fields)):
        out[i] = (
            FrameMessage(stream, instance, seq, time, skeleton_id, positions[k])
            if ok[k]
            else ProtocolError(_BAD_POSITIONS)
        )
    return True


_BAD_POSITIONS = f"positions contain nan or inf, or values beyond +-{MAX_VALUE:g}"


def _positions(payload: bytes, joints: int) -> NDArray[np.float32]:
    if len(payload) != 12 * joints:
        raise ProtocolError(f"payload of {len(payload)} bytes, expected {12 * joints} for {joints} joints")
    p = np.frombuffer(payload, dtype=_F32).reshape(joints, 3)
    if not within_bounds(p[None])[0]:
        raise ProtocolError(_BAD_POSITIONS)
    return p


# OSC ----------------------------------------------------------------------------------------


def _osc(address: str, args: list[tuple[str, str | bytes | int | float]]) -> bytes:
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
        _osc(
            "/mocap/skeleton",
            [
                ("s", stream),
                ("i", header["instance"]),
                ("i", header["skeleton_id"]),
                ("i", k),
                ("i", len(pieces)),
                ("s", piece),
            ],
        )
        for k, piece in enumerate(pieces)
    ]


def frame_osc(stream: str, instance: int, seq: int, fps: float, skeleton_id: int, positions: NDArray) -> bytes:
    """The datagram of one frame."""
    blob = np.ascontiguousarray(positions, dtype=_F32).tobytes()
    dgram = _osc(
        "/mocap/frame",
        [("s", stream), ("i", int(seq)), ("f", seq / fps), ("b", blob), ("i", int(instance)), ("i", int(skeleton_id))],
    )
    if len(dgram) > OSC_SAFE_DATAGRAM:
        raise ValueError(f"a frame of {len(positions)} joints takes {len(dgram)} bytes, over {OSC_SAFE_DATAGRAM}")
    return dgram


def end_osc(stream: str, instance: int, seq: int) -> bytes:
    return _osc("/mocap/end", [("s", stream), ("i", int(instance)), ("i", int(seq))])


class SkeletonAssembler:
    """Joins ``/mocap/skeleton`` parts; keeps only the newest (instance, id) per stream.

    At most :data:`MAX_ASSEMBLING` streams are assembled at once and their
    parts hold at most :data:`MAX_SKELETON_HEADER` characters: a part beyond
    either bound raises :class:`ProtocolError` (the oldest assembly is
    dropped to make room), so a peer cannot make it hold memory without bound.
    """

    def __init__(self) -> None:
        self._parts: dict[str, tuple[tuple[int, int], dict[int, str], int]] = {}

    def add(
        self, stream: str, instance: int, skeleton_id: int, part: int, parts: int, text: str
    ) -> SkeletonMessage | None:
        if not 0 <= part < parts <= 1024:
            raise ProtocolError(f"skeleton part {part} of {parts}")
        if not 0 < len(stream) <= MAX_NAME or not (0 <= instance <= MAX_ID and 0 <= skeleton_id <= MAX_ID):
            raise ProtocolError(f"skeleton part: bad stream name or ids ({_short(stream)}, {instance}, {skeleton_id})")
        key = (instance, skeleton_id)
        held = self._parts.get(stream)
        if held is None or held[0] != key or held[2] != parts:
            held = (key, {}, parts)
            self._parts.pop(stream, None)
            dropped = None
            if len(self._parts) >= MAX_ASSEMBLING:
                dropped = next(iter(self._parts))
                del self._parts[dropped]
            self._parts[stream] = held
            if dropped is not None:
                raise ProtocolError(
                    f"more than {MAX_ASSEMBLING} skeletons in assembly: dropped stream {_short(dropped)}'s parts"
                )
        held[1][part] = text
        if sum(map(len, held[1].values())) > MAX_SKELETON_HEADER:
            del self._parts[stream]
            raise ProtocolError(f"skeleton parts of stream {_short(stream)} exceed {MAX_SKELETON_HEADER} characters")
        if len(held[1]) < parts:
            return None
        del self._parts[stream]
        joined = "".join(held[1][k] for k in range(parts))
        h = _header(joined.encode())
        if h.get("type") != "skeleton":
            raise ProtocolError("skeleton parts do not join into a skeleton message")
        return _skeleton_from_header(h)


_OSC_TAGS = {b"/mocap/frame": b",sifbii", b"/mocap/skeleton": b",siiiis", b"/mocap/end": b",sii"}


def decode_osc(dgram: bytes, assembler: SkeletonAssembler) -> SkeletonMessage | FrameMessage | EndMessage | None:
    """Decode one OSC datagram (None: a skeleton part, waiting for the others)."""
    from pythonosc.osc_message import OscMessage

    # our three messages' address and type tags, checked before python-osc parses (it logs a warning on the
    # root logger for every unknown type tag: a flood of garbage would flood stderr)
    head = bytes(dgram[:64])
    raw_address, _, rest = head.partition(b"\0")
    tags = rest.lstrip(b"\0").partition(b"\0")[0]
    if not raw_address.startswith(b"/") or not tags.startswith(b","):
        raise ProtocolError("not an OSC message: no address and type tags")
    if _OSC_TAGS.get(raw_address) != tags:
        text = f"{raw_address.decode('latin-1')} {tags.decode('latin-1')}"
        raise ProtocolError(f"unexpected OSC message {' '.join(text.split())[:80]}")
    try:
        msg = OscMessage(dgram)
        address, args = msg.address, list(msg.params)
    except Exception as e:  # python-osc's parser raises several types (ParseError, struct.error, IndexError, ...)
        raise ProtocolError(" ".join(f"not an OSC message: {type(e).__name__}: {e}".split())[:200]) from None
    types = "".join(
        "s"
        if type(a) is str
        else "b"
        if type(a) is bytes
        else "f"
        if type(a) is float
        else "i"
        if type(a) is int
        else "?"
        for a in args
    )
    if address == "/mocap/frame" and types == "sifbii":
        stream, seq, time, blob, instance, skeleton_id = args
        if len(blob) % 12 or not 0 < len(blob) <= 12 * MAX_JOINTS:
            raise ProtocolError(f"frame blob of {len(blob)} bytes is not 1 to {MAX_JOINTS} joints of 12 bytes")
        h = {
            "stream": stream,
            "seq": seq,
            "time": time,
            "instance": instance,
            "skeleton_id": skeleton_id,
            "joints": len(blob) // 12,
        }
        try:
            fields = _frame_fields(h)
        except ProtocolError as e:
            raise ProtocolError(f"bad /mocap/frame: {e}") from None
        return FrameMessage(*fields[:5], _positions(blob, fields[5]))
    if address == "/mocap/skeleton" and types == "siiiis":
        return assembler.add(*args)
    if address == "/mocap/end" and types == "sii":
        h = {"stream": args[0], "instance": args[1], "seq": args[2]}
        try:
            return EndMessage(_text(h, "stream"), _int(h, "instance", 0, MAX_ID), _int(h, "seq", 0, MAX_SEQ))
        except ProtocolError as e:
            raise ProtocolError(f"bad /mocap/end: {e}") from None
    raise ProtocolError(f"unexpected OSC message {address[:60]} ,{types[:20]}")
