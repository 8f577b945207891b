"""The live events: what the live processor emits and every sink receives, as typed values.

A :class:`KeyframeEvent` is a committed keyframe. On the wire it is the JSON object of
``keyframe.<stream>`` (:func:`stream.sinks.zeromq.event_parts`), with these keys in this order
(the wire schema, version 2: version 1 without the last two)::

    stream, instance, seq, time, cluster, score, segment_start, segment_end,
    latency_frames, latency_ms, pose, candidate, moved

``seq`` is the keyframe's sequence number and ``time`` its stream time (s, ``seq / fps``);
``cluster`` the key frame's K-means cluster (-1: decided before the first model was fitted);
``score`` its cosine score (None if unknown: JSON null); ``segment_start`` .. ``segment_end`` the
frames it stands for (sequence numbers); ``latency_frames`` frames from the keyframe's arrival to
the arrival of the frame that decided it; ``latency_ms`` wall time from the keyframe's arrival to
the event; ``pose`` the key pose, (J, 3) world positions in file units, rounded to 0.1 mm-ish
(4 decimals); ``candidate`` the id of the :class:`CandidateEvent` it confirms (None when
candidates are off) and ``moved`` how far the key moved since that candidate (frames). When the
stream's frames carry rotations (its skeleton says ``rotations: "local-xyzw"``), a last key
``pose_rotations`` holds the key frame's local joint rotations, (J, 4) unit quaternions (x, y, z, w)
as they arrived, rounded to 6 decimals; streams without rotations leave it out, so their events are
as before.

A :class:`CandidateEvent` announces a provisional key and a :class:`RetractEvent` withdraws one
(``candidate.<stream>``, a ``type`` key first): see :mod:`stream.live.candidates`.

``arrival`` is not on the wire: the key frame's arrival on the processor's clock (perf_counter
seconds, the LSL clock on Linux; for an LSL source, the sample's own timestamp), for sinks that
stamp events with their frame's time (the LSL marker stream). It is not compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import ClassVar

import orjson

__all__ = [
    "KINDS",
    "CandidateEvent",
    "KeyframeEvent",
    "LiveEvent",
    "RetractEvent",
    "event_from_json",
    "event_kind",
    "event_bytes",
    "event_text",
    "event_topic",
]


def event_bytes(doc: dict) -> bytes:
    """An event's wire object (:meth:`KeyframeEvent.to_json`) as compact JSON in UTF-8: what every
    sink that writes events as text sends or stores. orjson writes it (a tenth of the time the
    standard library takes for a pose with rotations: 4 against 46 us); the same values, and the
    same text but for small exponents (``-0.000039`` for ``-3.9e-05``). Every number in an event is
    finite (the frames are checked on the way in)."""
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)  # numpy scalars too (a time of seq / fps)


def event_text(doc: dict) -> str:
    """:func:`event_bytes` as text."""
    return event_bytes(doc).decode()


@dataclass(frozen=True, slots=True)
class KeyframeEvent:
    kind: ClassVar[str] = "keyframe"
    stream: str
    instance: int
    seq: int
    time: float
    cluster: int
    score: float | None
    segment_start: int
    segment_end: int
    latency_frames: int
    latency_ms: float
    pose: tuple[tuple[float, ...], ...]
    candidate: int | None = None
    moved: int = 0
    pose_rotations: tuple[tuple[float, ...], ...] | None = None
    arrival: float = field(default=math.nan, compare=False)

    def to_json(self, lists: bool = True) -> dict:
        """The wire object (a dict in the schema's key order; ``pose`` as lists; ``pose_rotations``
        only when the stream carries rotations). ``lists=False`` leaves the pose rows tuples, for
        :func:`event_bytes` (which writes them as arrays alike): 2.5 us less an event."""
        return _wire(self, {}, lists)

    @classmethod
    def from_json(cls, doc: dict) -> KeyframeEvent:
        """An event from its wire object; ValueError names a missing or ill-typed field."""
        return _read(cls, doc)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


_NAMES: dict[type, tuple[str, ...]] = {}  # each event class's wire fields, in order


def _wire(event, doc: dict, lists: bool = True) -> dict:
    """``doc`` followed by the event's fields in order, ``pose`` and ``pose_rotations`` (when it has
    them) as lists (or left tuples), the latter left out when None (a stream without rotations),
    ``arrival`` never (not on the wire)."""
    names = _NAMES.get(type(event))
    if names is None:
        names = _NAMES[type(event)] = tuple(f.name for f in fields(event) if f.name != "arrival")
    doc.update(zip(names, map(event.__getattribute__, names)))
    if "pose" in doc:
        if event.pose_rotations is None:
            del doc["pose_rotations"]
        elif lists:
            doc["pose_rotations"] = list(map(list, event.pose_rotations))
        if lists:
            doc["pose"] = list(map(list, event.pose))
    return doc


@dataclass(frozen=True, slots=True)
class CandidateEvent:
    """A provisional keyframe, announced before it may be committed: ``id`` (unique within the
    stream's instance, from 0), its frame ``seq`` and stream ``time`` (s), the frame's
    ``cluster`` (-1 before the first model) and ``score`` (None if unknown), ``latency_frames``
    and ``latency_ms`` from the frame's arrival to the announcement, its ``pose`` (J, 3). A
    later :class:`KeyframeEvent` with ``candidate == id`` confirms it, or a
    :class:`RetractEvent` withdraws it."""

    kind: ClassVar[str] = "candidate"
    stream: str
    instance: int
    id: int
    seq: int
    time: float
    cluster: int
    score: float | None
    latency_frames: int
    latency_ms: float
    pose: tuple[tuple[float, ...], ...]
    pose_rotations: tuple[tuple[float, ...], ...] | None = None
    arrival: float = field(default=math.nan, compare=False)

    def to_json(self, lists: bool = True) -> dict:
        """The wire object: ``type: "candidate"`` then the fields in order (``pose`` as lists, or
        tuples with ``lists=False``, as :meth:`KeyframeEvent.to_json`; ``pose_rotations`` only when
        the stream carries rotations)."""
        return _wire(self, {"type": "candidate"}, lists)

    @classmethod
    def from_json(cls, doc: dict) -> CandidateEvent:
        """A candidate from its wire object (its ``type`` key included); ValueError names a missing
        or ill-typed field."""
        return _read(cls, doc)


@dataclass(frozen=True, slots=True)
class RetractEvent:
    """Candidate ``id`` (at frame ``seq``, stream ``time`` s) will not become a keyframe: the
    committed keys passed it, or its delay bound did; ``latency_frames`` and ``latency_ms`` from
    its frame's arrival to the retraction."""

    kind: ClassVar[str] = "retract"
    stream: str
    instance: int
    id: int
    seq: int
    time: float
    latency_frames: int
    latency_ms: float
    arrival: float = field(default=math.nan, compare=False)

    def to_json(self, lists: bool = True) -> dict:
        """The wire object: ``type: "retract"`` then the fields in order (``lists``: as the others')."""
        return _wire(self, {"type": "retract"})

    @classmethod
    def from_json(cls, doc: dict) -> RetractEvent:
        """A retraction from its wire object (its ``type`` key included); ValueError names a missing
        or ill-typed field."""
        return _read(cls, doc)


#: Everything the processor emits, in the order it decided it.
LiveEvent = KeyframeEvent | CandidateEvent | RetractEvent

#: Each kind's type, by its name (a wire object's ``type``; a keyframe's object has none).
KINDS: dict[str, type[KeyframeEvent] | type[CandidateEvent] | type[RetractEvent]] = {
    "keyframe": KeyframeEvent,
    "candidate": CandidateEvent,
    "retract": RetractEvent,
}


def event_kind(doc: dict) -> str:
    """A wire object's kind: its ``type`` (``candidate``, ``retract``; a line of ``kfm monitor
    --events-tcp`` says ``keyframe`` too), ``keyframe`` without one. ValueError for another."""
    kind = doc.get("type", "keyframe")
    if kind not in KINDS:
        raise ValueError(f"not a live event: type {kind!r}")
    return kind


def event_topic(doc: dict) -> str:
    """The ZeroMQ topic of an event's wire object: ``keyframe.<stream>`` for a committed keyframe,
    ``candidate.<stream>`` for a candidate and for its retraction (so ``keyframe.`` subscribers get
    the committed keys only)."""
    return f"{'keyframe' if event_kind(doc) == 'keyframe' else 'candidate'}.{doc['stream']}"


def event_from_json(doc: dict) -> LiveEvent:
    """Any live event from its wire object, by its kind (:func:`event_kind`); ValueError names what is
    wrong with it."""
    if not isinstance(doc, dict):
        raise ValueError("a live event is a JSON object")
    return KINDS[event_kind(doc)].from_json(doc)


# fields each kind may leave out (before version 2, or a stream without rotations), and the types of the rest
_OPTIONAL = {"arrival", "candidate", "moved", "pose_rotations"}
_WHOLE = {"instance", "seq", "id", "cluster", "segment_start", "segment_end", "latency_frames", "moved"}
_NUMBERS = {"time", "latency_ms"}


def _read(cls, doc: dict):
    """An event of type ``cls`` from its wire object: each field checked, ``pose`` and
    ``pose_rotations`` as tuples; ValueError naming the field (``<kind> event: ...``)."""
    what = f"{cls.kind} event"
    if not isinstance(doc, dict):
        raise ValueError(f"a {what} is a JSON object")
    values = {}
    for f in fields(cls):
        if f.name in _OPTIONAL and f.name not in doc:
            continue
        if f.name not in doc:
            raise ValueError(f"{what} without {f.name!r}")
        values[f.name] = doc[f.name]
    for name, v in values.items():
        if (name in _WHOLE or (name == "candidate" and v is not None)) and type(v) is not int:
            raise ValueError(f"{what}: {name} must be a whole number, not {v!r}")
        if (name in _NUMBERS or (name == "score" and v is not None)) and not _number(v):
            raise ValueError(f"{what}: {name} must be a finite number, not {v!r}")
    if type(values["stream"]) is not str:
        raise ValueError(f"{what}: stream must be a string")
    if "pose" in values:
        pose = values["pose"]
        if not isinstance(pose, list) or not all(
            isinstance(row, list) and len(row) == 3 and all(isinstance(v, (int, float)) for v in row) for row in pose
        ):
            raise ValueError(f"{what}: pose must be a list of [x, y, z] rows")
        values["pose"] = tuple(tuple(float(v) for v in row) for row in pose)
        q = values.get("pose_rotations")
        if q is not None:
            if (
                not isinstance(q, list)
                or len(q) != len(pose)
                or not all(isinstance(row, list) and len(row) == 4 and all(_number(v) for v in row) for row in q)
            ):
                raise ValueError(f"{what}: pose_rotations must be a list of [x, y, z, w] rows, one per joint")
            values["pose_rotations"] = tuple(tuple(float(v) for v in row) for row in q)
    return cls(**values)
