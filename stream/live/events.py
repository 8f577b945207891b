"""The keyframe event: what the live processor emits and every sink receives, as one typed value.

On the wire it is the JSON object of ``keyframe.<stream>`` (:func:`stream.sinks.zeromq.event_parts`), with
these keys in this order (the wire schema, version 1)::

    stream, instance, seq, time, cluster, score, segment_start, segment_end,
    latency_frames, latency_ms, pose

``seq`` is the keyframe's sequence number and ``time`` its stream time (s, ``seq / fps``);
``score`` its cosine score (None if unknown: JSON null); ``segment_start`` .. ``segment_end`` the
frames it stands for (sequence numbers); ``latency_frames`` frames from the keyframe to the decision;
``latency_ms`` wall time from the keyframe's arrival to the event; ``pose`` the key pose, (J, 3)
world positions in file units, rounded to 0.1 mm-ish (4 decimals).

``arrival`` is not on the wire: the key frame's arrival on the processor's clock (perf_counter
seconds, the LSL clock on Linux; for an LSL source, the sample's own timestamp), for sinks that
stamp events with their frame's time (the LSL marker stream). It is not compared.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields

__all__ = ["KeyframeEvent", "event_text"]


def event_text(doc: dict) -> str:
    """An event's wire object (:meth:`KeyframeEvent.to_json`) as compact JSON: what every sink
    that writes events as text sends or stores."""
    return json.dumps(doc, separators=(",", ":"), allow_nan=False)


@dataclass(frozen=True, slots=True)
class KeyframeEvent:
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
    arrival: float = field(default=math.nan, compare=False)

    def to_json(self) -> dict:
        """The wire object (a dict in the schema's key order; ``pose`` as lists)."""
        doc = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "arrival"}
        doc["pose"] = [list(row) for row in self.pose]
        return doc

    @classmethod
    def from_json(cls, doc: dict) -> KeyframeEvent:
        """An event from its wire object; ValueError names a missing or ill-typed field."""
        if not isinstance(doc, dict):
            raise ValueError("a keyframe event is a JSON object")
        values = {}
        for f in fields(cls):
            if f.name == "arrival":
                continue
            if f.name not in doc:
                raise ValueError(f"keyframe event without {f.name!r}")
            values[f.name] = doc[f.name]
        for name in ("instance", "seq", "cluster", "segment_start", "segment_end", "latency_frames"):
            if type(values[name]) is not int:
                raise ValueError(f"keyframe event: {name} must be a whole number, not {values[name]!r}")
        for name in ("time", "latency_ms") + (("score",) if values["score"] is not None else ()):
            v = values[name]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"keyframe event: {name} must be a finite number, not {v!r}")
        if type(values["stream"]) is not str:
            raise ValueError("keyframe event: stream must be a string")
        pose = values["pose"]
        if not isinstance(pose, list) or not all(
            isinstance(row, list) and len(row) == 3 and all(isinstance(v, (int, float)) for v in row) for row in pose
        ):
            raise ValueError("keyframe event: pose must be a list of [x, y, z] rows")
        values["pose"] = tuple(tuple(float(v) for v in row) for row in pose)
        return cls(**values)
