"""The typed keyframe event: the wire object's schema and order, and a round trip through JSON."""

from __future__ import annotations

import json

import pytest

from replay import load_motion
from replay.data import DEMO_CLIP
from stream.live.events import KeyframeEvent
from stream.live.processor import KeyframeProcessor
from stream.sinks.zeromq import event_parts

#: The keyframe event's wire schema, in order (docs/protocol.md): the one list the tests compare with.
SCHEMA = [
    "stream",
    "instance",
    "seq",
    "time",
    "cluster",
    "score",
    "segment_start",
    "segment_end",
    "latency_frames",
    "latency_ms",
    "pose",
    "candidate",
    "moved",
]


@pytest.fixture(scope="module")
def events() -> list[KeyframeEvent]:
    m = load_motion(DEMO_CLIP)
    p = KeyframeProcessor(m.skeleton, m.fps, "walk")
    return p.learn_many(m.positions) + p.flush()


def test_the_processor_emits_typed_events_whose_json_keeps_the_wire_schema(events):
    assert events and all(isinstance(e, KeyframeEvent) for e in events)
    for e in events:
        doc = e.to_json()
        assert list(doc) == SCHEMA
        assert isinstance(doc["pose"], list) and all(isinstance(row, list) and len(row) == 3 for row in doc["pose"])
        topic, header = event_parts(doc)
        assert topic == b"keyframe.walk" and json.loads(header) == doc


def test_an_event_survives_the_wire_unchanged(events):
    for e in events:
        back = KeyframeEvent.from_json(json.loads(json.dumps(e.to_json())))
        assert back == e and hash(back) == hash(e)


@pytest.mark.parametrize(
    "change,message",
    [
        (lambda d: d.pop("seq"), "without 'seq'"),
        (lambda d: d.update(seq=1.5), "seq must be a whole number"),
        (lambda d: d.update(time=float("nan")), "time must be a finite number"),
        (lambda d: d.update(score="0.5"), "score must be a finite number"),
        (lambda d: d.update(pose=[[0, 1]]), "pose must be a list"),
        (lambda d: d.update(stream=3), "stream must be a string"),
    ],
)
def test_from_json_names_the_bad_field(events, change, message):
    doc = events[0].to_json()
    change(doc)
    with pytest.raises(ValueError, match=message):
        KeyframeEvent.from_json(doc)
