"""The wire over NATS JetStream: subjects, stream names, and one message's bytes (no sockets).

A frame message over NATS is the ZeroMQ message (:mod:`replay.wire.zeromq`: topic, JSON header,
payload) with its parts laid end to end, each after its length (u32, little-endian), on one
subject per stream. JetStream keeps the messages in two streams:

================= ======================================= =========================================
JetStream stream  subjects                                what
================= ======================================= =========================================
``KFM_FRAMES``    published ``kfm.frames.<stream>``;      every skeleton, frame, batch and end
                  kept as ``kfm.frames.<p>.<stream>``     message, in a partition ``p`` of the name
``KFM_EVENTS``    ``kfm.events.<stream>.<kind>``          the monitors' events: ``keyframe``,
                                                          ``candidate``, ``retract`` (their JSON)
================= ======================================= =========================================

The partition is the server's: the frames stream maps ``kfm.frames.*`` to
``kfm.frames.{{partition(P,1)}}.{{wildcard(1)}}`` (a hash of the stream name, the same on every
server), so a publisher need not know how many partitions there are, and a monitor consumes a
partition as ``kfm.frames.<p>.*``. Stream names are subject tokens: no dots, spaces or wildcards.

Every message carries a ``Nats-Msg-Id``: the server drops a message whose id it has stored within
its duplicate window, which makes a publisher's retry, or two monitors' same event, one message.
"""

from __future__ import annotations

import re
import struct

from replay.wire.messages import ProtocolError

__all__ = [
    "EVENTS_STREAM",
    "EVENT_KINDS",
    "FRAMES_STREAM",
    "MAX_PARTS",
    "check_stream_name",
    "event_subject",
    "frames_subject",
    "pack",
    "partition_subjects",
    "partitions_of",
    "partition_transform",
    "stream_of",
    "unpack",
]

FRAMES_STREAM = "KFM_FRAMES"
EVENTS_STREAM = "KFM_EVENTS"
EVENT_KINDS = ("keyframe", "candidate", "retract")
MAX_PARTS = 4  # topic, header, positions, rotations
_LENGTH = struct.Struct("<I")
_TOKEN = re.compile(r"[^\s.*>]+")
_TRANSFORM = re.compile(r"^kfm\.frames\.\{\{\s*partition\(\s*(\d+)\s*,\s*1\s*\)\s*\}\}\.\{\{\s*wildcard\(1\)\s*\}\}$")


def check_stream_name(name: str) -> str:
    """``name`` if it can be a subject token (what a stream is called over NATS); ValueError says why not."""
    if not name or not _TOKEN.fullmatch(name):
        raise ValueError(
            f"stream name {name!r} cannot go over NATS: it must be one subject token (no dots, spaces, * or >)"
        )
    return name


def frames_subject(stream: str) -> str:
    """Where a publisher sends ``stream``'s messages: ``kfm.frames.<stream>``."""
    return f"kfm.frames.{check_stream_name(stream)}"


def partition_transform(partitions: int) -> tuple[str, str]:
    """The frames stream's subject mapping (source, destination) into ``partitions`` partitions."""
    if not 1 <= partitions <= 1024:
        raise ValueError(f"partitions must be 1 to 1024, not {partitions}")
    return "kfm.frames.*", f"kfm.frames.{{{{partition({partitions},1)}}}}.{{{{wildcard(1)}}}}"


def partitions_of(destination: str) -> int | None:
    """The partition count a frames stream's mapping destination says, or None if it is not ours."""
    m = _TRANSFORM.match(destination or "")
    return int(m.group(1)) if m else None


def partition_subjects(p: int) -> str:
    """The stored subjects of partition ``p``: ``kfm.frames.<p>.*``."""
    return f"kfm.frames.{p}.*"


def stream_of(subject: str) -> str:
    """The stream a stored subject names (``kfm.frames.<p>.<stream>`` or ``kfm.events.<stream>.<kind>``)."""
    parts = subject.split(".")
    if len(parts) == 4 and parts[:2] == ["kfm", "frames"]:
        return parts[3]
    if len(parts) == 4 and parts[:2] == ["kfm", "events"]:
        return parts[2]
    raise ProtocolError(f"subject {subject[:80]!r} is not kfm.frames.<p>.<stream> or kfm.events.<stream>.<kind>")


def event_subject(stream: str, kind: str) -> str:
    """``kfm.events.<stream>.<kind>``, kind one of :data:`EVENT_KINDS`."""
    if kind not in EVENT_KINDS:
        raise ValueError(f"unknown event kind {kind!r}")
    return f"kfm.events.{check_stream_name(stream)}.{kind}"


def pack(parts: list[bytes] | tuple) -> bytes:
    """A ZeroMQ message's parts (bytes or buffers) as one NATS payload: each after its u32 length."""
    out = bytearray()
    for part in parts:
        b = memoryview(part).cast("B")
        out += _LENGTH.pack(len(b))
        out += b
    return bytes(out)


def unpack(data: bytes) -> list[bytes]:
    """The parts of a :func:`pack` payload; :class:`~replay.wire.ProtocolError` if it is not one."""
    parts: list[bytes] = []
    view = memoryview(data)
    at = 0
    while at < len(view):
        if len(parts) == MAX_PARTS:
            raise ProtocolError(f"a NATS frame message has at most {MAX_PARTS} parts; bytes follow the last")
        if at + 4 > len(view):
            raise ProtocolError(f"a NATS frame message ends inside a part's length, at byte {at}")
        (n,) = _LENGTH.unpack_from(view, at)
        at += 4
        if at + n > len(view):
            raise ProtocolError(f"a NATS frame message's part {len(parts) + 1} says {n} bytes; {len(view) - at} follow")
        parts.append(bytes(view[at : at + n]))
        at += n
    if len(parts) < 2:
        raise ProtocolError(f"a NATS frame message has a topic and a header at least, not {len(parts)} part(s)")
    return parts
