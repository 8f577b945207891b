"""The typed keyframe event: the wire object's schema and order, and a round trip through JSON."""

from __future__ import annotations

import json

import pytest

from replay import load_motion
from replay.data import DEMO_CLIP
from stream.live.config import CandidateConfig, ProcessorConfig
from stream.live.events import CandidateEvent, KeyframeEvent, RetractEvent, event_from_json, event_kind, event_topic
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


def test_the_wire_text_is_the_standard_librarys_but_for_the_spelling_of_small_exponents(events):
    """event_text (orjson) and json.dumps give the same values, and the same text once each number
    is spelt as the standard library spells it (orjson writes -0.000039 for -3.9e-05)."""
    import re

    from stream.live.events import event_text

    def spelt(text: str) -> str:
        return re.sub(
            r"-?\d+(\.\d+)?(e-?\d+)?",
            lambda m: json.dumps(float(m.group())) if "." in m.group() or "e" in m.group() else m.group(),
            text,
        )

    for e in events:
        doc = e.to_json()
        ours, theirs = event_text(doc), json.dumps(doc, separators=(",", ":"), allow_nan=False)
        assert json.loads(ours) == json.loads(theirs) == doc
        assert spelt(ours) == spelt(theirs)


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


@pytest.fixture(scope="module")
def all_kinds() -> list:
    """The demo clip's events with candidates on (keyframes and candidates: its candidates are all
    confirmed), and a retraction."""
    m = load_motion(DEMO_CLIP)
    p = KeyframeProcessor(m.skeleton, m.fps, "walk", ProcessorConfig(candidates=CandidateConfig(), max_latency=0.25))
    return p.learn_many(m.positions) + p.flush() + [RetractEvent("walk", 0, 16, 40, 40 / m.fps, 9, 1.25)]


def test_every_kind_survives_the_wire_by_one_codec(all_kinds):
    kinds = {type(e) for e in all_kinds}
    assert kinds == {KeyframeEvent, CandidateEvent, RetractEvent}
    for e in all_kinds:
        doc = json.loads(json.dumps(e.to_json()))
        assert event_kind(doc) == e.kind and type(e).from_json(doc) == e
        back = event_from_json(doc)
        assert back == e and type(back) is type(e)
        topic = event_topic(doc)
        assert topic == ("keyframe.walk" if isinstance(e, KeyframeEvent) else "candidate.walk")
        assert event_parts(doc)[0] == topic.encode()


@pytest.mark.parametrize(
    "doc,message",
    [
        ({"type": "frame", "stream": "walk"}, "not a live event: type 'frame'"),
        ([1, 2], "a live event is a JSON object"),
        ({"type": "retract", "stream": "walk", "instance": 0, "id": 2.0}, "retract event without 'seq'"),
        (
            {"type": "retract", "stream": "walk", "instance": 0, "id": 2.0, "seq": 3}
            | {"time": 0.1, "latency_frames": 1, "latency_ms": 0.5},
            "retract event: id must be a whole number, not 2.0",
        ),
    ],
)
def test_the_codec_names_what_is_wrong(doc, message):
    with pytest.raises(ValueError, match=message):
        event_from_json(doc)


def test_a_candidates_bad_field_is_named(all_kinds):
    doc = next(e for e in all_kinds if isinstance(e, CandidateEvent)).to_json()
    with pytest.raises(ValueError, match="candidate event: score must be a finite number"):
        event_from_json(doc | {"score": float("inf")})
    with pytest.raises(ValueError, match="candidate event: pose must be a list"):
        CandidateEvent.from_json(doc | {"pose": "none"})


def test_the_wire_object_with_tuples_gives_the_same_bytes(all_kinds):
    """What the sinks write (``to_json(lists=False)``: the pose rows left tuples) is the same JSON as
    the wire object with lists, with and without rotations."""
    from dataclasses import replace

    from stream.live.events import event_bytes

    posed = [e for e in all_kinds if not isinstance(e, RetractEvent)]
    rotated = [replace(e, pose_rotations=tuple((0.0, 0.0, 0.6, 0.8) for _ in e.pose)) for e in posed]
    for e in all_kinds + rotated:
        doc = e.to_json(lists=False)
        assert list(doc) == list(e.to_json())
        assert event_bytes(doc) == event_bytes(e.to_json())
        assert event_from_json(json.loads(event_bytes(doc))) == e
