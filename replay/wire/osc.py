"""OSC: one bounded reader and one builder, pure, shared by the mocap messages over UDP (here), VMC
(:mod:`replay.wire.vmc`) and the ``/keyframe`` events (``stream.sinks.osc``).

The reader (:func:`read_packet`) takes what a peer sends and turns any malformed byte into one
:class:`~replay.wire.messages.ProtocolError`: nested bundles and elements are bounded, strings must
be UTF-8 with their NUL, every argument must fit the packet. The builder (:func:`message`,
:func:`bundle`) writes OSC 1.0: strings NUL-padded to 4 bytes, big-endian int32 and float32, blobs
sized and padded, bundles with the "immediately" timetag.

The mocap messages, for programs that speak OSC rather than ZeroMQ:

- ``/mocap/skeleton`` ``s i i i i s``: stream, instance, skeleton_id, part, parts, a piece of the
  skeleton header's JSON. A skeleton is cut into as many parts as needed to keep every datagram
  within :data:`~replay.wire.messages.OSC_SAFE_DATAGRAM` bytes (no IP fragmentation on an Ethernet
  LAN); the receiver joins the parts of one (instance, skeleton_id) and, if one is lost, waits for
  the next re-send.
- ``/mocap/frame`` ``s i f b i i``: stream, seq, time, blob of float32 (J, 3) little-endian,
  instance, skeleton_id. A frame of J joints takes ``12 J + 52`` bytes plus the stream name: 31
  joints fit in 480 bytes; more than 118 joints would exceed the safe size and are refused.
- ``/mocap/frames`` ``s i f b i i i``: stream, seq of the first frame, its time, blob of float32
  (count, J, 3) little-endian, instance, skeleton_id, count: consecutive frames of one stream in
  one datagram, as many as fit within the safe size (3 frames of 31 joints), frame i at
  ``time + i / fps`` with the stream's skeleton's rate.
- ``/mocap/end`` ``s i i``: stream, instance, seq.

When the stream's skeleton says its frames carry rotations (``"rotations": "local-xyzw"``), each
``/mocap/frame`` and ``/mocap/frames`` ends with one more blob, the frames' local rotations: float32
(J, 4) or (count, J, 4) unit quaternions x y z w, little-endian (``s i f b i i b``, ``s i f b i i i
b``). A frame then takes ``28 J + 52`` bytes plus the stream name (NUL-padded to 4): 31 joints take
928 bytes with a four-letter name, one frame per datagram; more than 50 joints do not fit, and ``kfm
replay --osc`` sends those as positions only.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_JOINTS
from replay.wire.messages import (
    F32,
    MAX_ASSEMBLING,
    MAX_BATCH,
    MAX_ID,
    MAX_NAME,
    MAX_SEQ,
    MAX_SKELETON_HEADER,
    OSC_SAFE_DATAGRAM,
    EndMessage,
    FrameMessage,
    FramesMessage,
    Message,
    ProtocolError,
    SkeletonMessage,
    block_from,
    frame_fields,
    int_field,
    parse_header,
    positions_from,
    rotations_from,
    shorten,
    skeleton_from_header,
    text_field,
)

__all__ = [
    "MAX_BUNDLE_DEPTH",
    "MAX_ELEMENTS",
    "SkeletonAssembler",
    "bundle",
    "decode_osc",
    "end_osc",
    "frame_osc",
    "frames_osc",
    "frames_in",
    "message",
    "read_packet",
    "skeleton_osc",
]

#: Nested bundles followed, and elements read, in one packet at most.
MAX_BUNDLE_DEPTH = 4
MAX_ELEMENTS = 1024
_IMMEDIATELY = struct.pack(">Q", 1)


# -- the builder --------------------------------------------------------------------------------------


def _padded(data: bytes) -> bytes:
    """``data`` and a NUL, padded with NULs to a multiple of 4 (an OSC string)."""
    return data + b"\0" * (4 - len(data) % 4)


def message(address: str, args: Sequence[tuple[str, str | bytes | int | float]]) -> bytes:
    """One OSC message: ``args`` as ``(tag, value)`` pairs, tags ``s``, ``i``, ``f``, ``b``."""
    tags = "," + "".join(tag for tag, _ in args)
    out = [_padded(address.encode()), _padded(tags.encode())]
    for tag, value in args:
        if tag == "s":
            out.append(_padded(str(value).encode()))
        elif tag == "i":
            out.append(struct.pack(">i", int(value)))  # type: ignore[arg-type]
        elif tag == "f":
            out.append(struct.pack(">f", float(value)))  # type: ignore[arg-type]
        elif tag == "b":
            blob = bytes(value)  # type: ignore[arg-type]
            out.append(struct.pack(">i", len(blob)) + blob + b"\0" * (-len(blob) % 4))
        else:
            raise ValueError(f"OSC type tag {tag!r}: the builder writes s, i, f and b")
    return b"".join(out)


def bundle(messages: Sequence[bytes]) -> bytes:
    """One OSC bundle of ``messages`` (from :func:`message`), timetag "immediately"."""
    return b"#bundle\0" + _IMMEDIATELY + b"".join(struct.pack(">i", len(m)) + m for m in messages)


# -- the reader ---------------------------------------------------------------------------------------


def _string(data: bytes, at: int) -> tuple[str, int]:
    end = data.find(b"\0", at)
    if end < 0:
        raise ProtocolError("OSC string without its NUL")
    try:
        text = data[at:end].decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("OSC string is not UTF-8") from None
    return text, (end + 4) & ~3


def _message(data: bytes) -> tuple[str, list[object]]:
    address, at = _string(data, 0)
    if not address.startswith("/"):
        raise ProtocolError(f"not an OSC message: address {address[:40]!r}")
    if at >= len(data):
        return address, []  # an old-style message without type tags: no arguments
    tags, at = _string(data, at)
    if not tags.startswith(","):
        raise ProtocolError(f"{address[:60]}: type tags {tags[:20]!r} do not start with ','")
    numeric = tags[2:] if tags[1:2] == "s" else ""
    if numeric and numeric.strip("fi") == "":  # a name and numbers, VMC's usual shape: one unpack for the numbers
        name, at = _string(data, at)
        if at + 4 * len(numeric) > len(data):
            raise ProtocolError(f"{address[:60]}: arguments end early")
        return address, [name, *struct.unpack_from(">" + numeric, data, at)]
    args: list[object] = []
    for tag in tags[1:]:
        if tag in "fi":
            if at + 4 > len(data):
                raise ProtocolError(f"{address[:60]}: arguments end early")
            args.append(struct.unpack_from(">f" if tag == "f" else ">i", data, at)[0])
            at += 4
        elif tag == "d":
            if at + 8 > len(data):
                raise ProtocolError(f"{address[:60]}: arguments end early")
            args.append(struct.unpack_from(">d", data, at)[0])
            at += 8
        elif tag == "s":
            text, at = _string(data, at)
            args.append(text)
        elif tag == "b":
            if at + 4 > len(data):
                raise ProtocolError(f"{address[:60]}: arguments end early")
            (size,) = struct.unpack_from(">i", data, at)
            if size < 0 or at + 4 + size > len(data):
                raise ProtocolError(f"{address[:60]}: a blob of {size} bytes does not fit the packet")
            args.append(data[at + 4 : at + 4 + size])
            at += 4 + size + (-size % 4)
        elif tag in "TF":
            args.append(tag == "T")
        else:
            raise ProtocolError(f"{address[:60]}: unsupported OSC type tag {tag!r}")
    return address, args


def read_packet(data: bytes, depth: int = 0) -> Iterator[tuple[str, list[object]]]:
    """The (address, arguments) of every message in an OSC packet, bundles unpacked in order
    (their timetags ignored: a message is handled when it arrives). ProtocolError names the problem."""
    data = bytes(data)
    if not data.startswith(b"#bundle\0"):
        yield _message(data)
        return
    if depth >= MAX_BUNDLE_DEPTH:
        raise ProtocolError(f"OSC bundles nested deeper than {MAX_BUNDLE_DEPTH}")
    at, count = 16, 0
    while at < len(data):
        if at + 4 > len(data):
            raise ProtocolError("OSC bundle element without its size")
        (size,) = struct.unpack_from(">i", data, at)
        if size <= 0 or size % 4 or at + 4 + size > len(data):
            raise ProtocolError(f"OSC bundle element of {size} bytes does not fit the packet")
        count += 1
        if count > MAX_ELEMENTS:
            raise ProtocolError(f"OSC bundle with more than {MAX_ELEMENTS} elements")
        yield from read_packet(data[at + 4 : at + 4 + size], depth + 1)
        at += 4 + size


# -- the mocap messages -------------------------------------------------------------------------------


def skeleton_osc(header: dict, limit: int = OSC_SAFE_DATAGRAM) -> list[bytes]:
    """Datagrams of a skeleton: its JSON in as many parts as keep each within ``limit`` bytes."""
    text = json.dumps(header, separators=(",", ":"))
    stream = header["stream"]
    overhead = len(message("/mocap/skeleton", [("s", stream), ("i", 0), ("i", 0), ("i", 0), ("i", 0), ("s", "")]))
    room = limit - overhead - 4  # an OSC string is padded to 4 bytes, with at least one NUL
    if room < 64:
        raise ValueError(f"stream name {stream!r} leaves no room in a {limit}-byte datagram")
    pieces = [text[i : i + room] for i in range(0, len(text), room)]
    return [
        message(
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


def frame_osc(
    stream: str, instance: int, seq: int, fps: float, skeleton_id: int, positions: NDArray, rotations=None
) -> bytes:
    """The datagram of one frame (positions (J, 3), rotations (J, 4) when the stream carries them);
    ValueError when it would not fit the safe size."""
    blob = np.ascontiguousarray(positions, dtype=F32).tobytes()
    args: list[tuple[str, str | bytes | int | float]] = [("s", stream), ("i", int(seq)), ("f", seq / fps)]
    args += [("b", blob), ("i", int(instance)), ("i", int(skeleton_id))]
    if rotations is not None:
        args.append(("b", np.ascontiguousarray(rotations, dtype=F32).tobytes()))
    dgram = message("/mocap/frame", args)
    if len(dgram) > OSC_SAFE_DATAGRAM:
        what = "with rotations " if rotations is not None else ""
        raise ValueError(f"a frame of {len(positions)} joints {what}takes {len(dgram)} bytes, over {OSC_SAFE_DATAGRAM}")
    return dgram


def frames_osc(
    stream: str, instance: int, seq: int, fps: float, skeleton_id: int, positions: NDArray, rotations=None
) -> list[bytes]:
    """Datagrams of consecutive frames from ``seq`` (positions (n, J, 3), rotations (n, J, 4) or None):
    as many frames in each as keep it within the safe size (a frame alone, ``/mocap/frame``, when only
    one fits or is left)."""
    p = np.ascontiguousarray(positions, dtype=F32)
    q = None if rotations is None else np.ascontiguousarray(rotations, dtype=F32)
    n, joints = p.shape[:2]
    tail = [] if q is None else [("b", b"")]
    fields = [("s", stream), ("i", 0), ("f", 0.0), ("b", b""), ("i", 0), ("i", 0), ("i", 0)]
    empty = message("/mocap/frames", [*fields, *tail])  # type: ignore[list-item]
    per = max(1, (OSC_SAFE_DATAGRAM - len(empty)) // ((12 if q is None else 28) * joints))
    out = []
    for lo in range(0, n, per):
        block = p[lo : lo + per]
        s = seq + lo
        if len(block) == 1:
            out.append(frame_osc(stream, instance, s, fps, skeleton_id, block[0], None if q is None else q[lo]))
            continue
        args: list[tuple[str, str | bytes | int | float]] = [("s", stream), ("i", int(s)), ("f", s / fps)]
        args += [("b", block.tobytes()), ("i", int(instance)), ("i", int(skeleton_id)), ("i", len(block))]
        if q is not None:
            args.append(("b", q[lo : lo + per].tobytes()))
        out.append(message("/mocap/frames", args))
    return out


def end_osc(stream: str, instance: int, seq: int) -> bytes:
    return message("/mocap/end", [("s", stream), ("i", int(instance)), ("i", int(seq))])


class SkeletonAssembler:
    """Joins ``/mocap/skeleton`` parts; keeps only the newest (instance, id) per stream.

    At most :data:`~replay.wire.messages.MAX_ASSEMBLING` streams are assembled at once and their
    parts hold at most :data:`~replay.wire.messages.MAX_SKELETON_HEADER` characters: a part beyond
    either bound raises :class:`ProtocolError` (the oldest assembly is dropped to make room), so a
    peer cannot make it hold memory without bound.
    """

    def __init__(self) -> None:
        self._parts: dict[str, tuple[tuple[int, int], dict[int, str], int]] = {}

    def add(
        self, stream: str, instance: int, skeleton_id: int, part: int, parts: int, text: str
    ) -> SkeletonMessage | None:
        if not 0 <= part < parts <= 1024:
            raise ProtocolError(f"skeleton part {part} of {parts}")
        if not 0 < len(stream) <= MAX_NAME or not (0 <= instance <= MAX_ID and 0 <= skeleton_id <= MAX_ID):
            raise ProtocolError(f"skeleton part: bad stream name or ids ({shorten(stream)}, {instance}, {skeleton_id})")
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
                    f"more than {MAX_ASSEMBLING} skeletons in assembly: dropped stream {shorten(dropped)}'s parts"
                )
        held[1][part] = text
        if sum(map(len, held[1].values())) > MAX_SKELETON_HEADER:
            del self._parts[stream]
            raise ProtocolError(f"skeleton parts of stream {shorten(stream)} exceed {MAX_SKELETON_HEADER} characters")
        if len(held[1]) < parts:
            return None
        del self._parts[stream]
        joined = "".join(held[1][k] for k in range(parts))
        h = parse_header(joined.encode())
        if h.get("type") != "skeleton":
            raise ProtocolError("skeleton parts do not join into a skeleton message")
        return skeleton_from_header(h)


_OSC_TAGS = {  # each message's type tags: without rotations, and with them
    b"/mocap/frame": (b",sifbii", b",sifbiib"),
    b"/mocap/frames": (b",sifbiii", b",sifbiiib"),
    b"/mocap/skeleton": (b",siiiis",),
    b"/mocap/end": (b",sii",),
}


def decode_osc(dgram: bytes, assembler: SkeletonAssembler) -> Message | None:
    """Decode one OSC datagram (None: a skeleton part, waiting for the others)."""
    # our three messages' address and type tags, checked before the arguments are read
    head = bytes(dgram[:64])
    raw_address, _, rest = head.partition(b"\0")
    tags = rest.lstrip(b"\0").partition(b"\0")[0]
    if not raw_address.startswith(b"/") or not tags.startswith(b","):
        raise ProtocolError("not an OSC message: no address and type tags")
    if tags not in _OSC_TAGS.get(raw_address, ()):
        text = f"{raw_address.decode('latin-1')} {tags.decode('latin-1')}"
        raise ProtocolError(f"unexpected OSC message {' '.join(text.split())[:80]}")
    address, args = _message(bytes(dgram))
    if address == "/mocap/frame":
        stream, seq, time, blob, instance, skeleton_id = args[:6]
        assert isinstance(blob, bytes)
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
            fields = frame_fields(h)
        except ProtocolError as e:
            raise ProtocolError(f"bad /mocap/frame: {e}") from None
        positions = positions_from(blob, fields[5])
        q = rotations_from(args[6], fields[5]) if len(args) == 7 else None  # type: ignore[arg-type]
        return FrameMessage(*fields[:5], positions, q)
    if address == "/mocap/frames":
        return _frames(args, assembler)
    if address == "/mocap/skeleton":
        return assembler.add(*args)  # type: ignore[arg-type]
    h = {"stream": args[0], "instance": args[1], "seq": args[2]}
    try:
        return EndMessage(text_field(h, "stream"), int_field(h, "instance", 0, MAX_ID), int_field(h, "seq", 0, MAX_SEQ))
    except ProtocolError as e:
        raise ProtocolError(f"bad /mocap/end: {e}") from None


def _frames(args: list, assembler: SkeletonAssembler) -> FramesMessage:
    """A ``/mocap/frames`` datagram's frames; the rate is the stream's, from its skeleton."""
    stream, seq, time, blob, instance, skeleton_id, count = args[:7]
    assert isinstance(blob, bytes)
    if type(count) is not int or not 1 <= count <= MAX_BATCH:
        raise ProtocolError(f"bad /mocap/frames: count {shorten(count)}: expected a whole number from 1 to {MAX_BATCH}")
    if len(blob) % (12 * count) or not 0 < len(blob) // count <= 12 * MAX_JOINTS:
        raise ProtocolError(f"frames blob of {len(blob)} bytes is not {count} frames of 1 to {MAX_JOINTS} joints")
    h = {"stream": stream, "seq": seq, "time": time, "instance": instance, "skeleton_id": skeleton_id, "joints": 1}
    try:
        fields = frame_fields(h)
    except ProtocolError as e:
        raise ProtocolError(f"bad /mocap/frames: {e}") from None
    joints = len(blob) // (12 * count)
    q = rotations_from(args[7], joints, count) if len(args) == 8 else None  # type: ignore[arg-type]
    return FramesMessage(*fields[:4], math.nan, fields[4], block_from(blob, count, joints), q)


def frames_in(dgram: bytes) -> int:
    """How many frames a datagram holds, without checking it (for counting what was left unread): a
    ``/mocap/frames`` datagram's count (its last argument), 1 for ``/mocap/frame``, else 0."""
    if dgram.startswith(b"/mocap/frames\0"):
        if b",sifbiiib\0" in dgram[:40]:  # the count comes before the rotations' blob: read the message
            try:
                count = _message(bytes(dgram))[1][6]
            except ProtocolError:
                return 1
        else:
            count = struct.unpack_from(">i", dgram, len(dgram) - 4)[0] if len(dgram) >= 4 else 1
        return count if type(count) is int and 1 <= count <= MAX_BATCH else 1
    return int(dgram.startswith(b"/mocap/frame\0"))
