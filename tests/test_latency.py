"""The delay bound holds at every value: each event arrives with the frame its ``latency_frames``
names, at most ``floor(--max-latency x fps)`` frames after its key frame, or the bound is refused
with one line naming the least this rate allows. Fed frame by frame, as a socket would."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from replay import load_motion
from replay.data import DEMO_CLIP
from stream import KeyframeProcessor, ProcessorConfig
from stream.live.config import CandidateConfig
from stream.live.events import CandidateEvent, KeyframeEvent, RetractEvent
from stream.live.selector import LatencyError, ThesisParams, params_of

WALK = load_motion(DEMO_CLIP)  # 120 Hz, 471 frames


def at_rate(fps: int) -> tuple[np.ndarray, float]:
    step = int(round(WALK.fps / fps))
    return WALK.positions[::step], WALK.fps / step


def frame_by_frame(positions, fps, config):
    """Events with the frame whose arrival returned them (the end of stream: the last frame)."""
    p = KeyframeProcessor(WALK.skeleton, fps, "walk", config)
    out = []
    for i, frame in enumerate(positions):
        out += [(e, i) for e in p.learn_one(frame)]
    return out + [(e, len(positions) - 1) for e in p.flush()]


@pytest.mark.parametrize("fps", [30, 60, 120])
@pytest.mark.parametrize("bound", [0.05, 0.1, 1.0])
@pytest.mark.parametrize("selector", ["error", "thesis"])
def test_every_event_keeps_the_bound_or_the_bound_is_refused(selector, bound, fps):
    positions, rate = at_rate(fps)
    config = ProcessorConfig(selector=params_of(selector), max_latency=bound, candidates=CandidateConfig())
    limit = int(bound * rate + 1e-9)
    try:
        events = frame_by_frame(positions, rate, config)
    except LatencyError as e:
        # refused at once, in one line that names the least bound at this rate, which is then kept
        assert "\n" not in str(e) and f"at {rate:g} Hz" in str(e)
        least = float(re.search(r"the least is ([\d.]+) s", str(e)).group(1))
        assert least > bound
        events = frame_by_frame(positions, rate, ProcessorConfig(selector=params_of(selector), max_latency=least))
        limit = int(least * rate + 1e-9)
        assert events
    keys = [(e, at) for e, at in events if isinstance(e, KeyframeEvent)]
    assert len(keys) >= 3
    for e, at in events:
        assert e.latency_frames == at - e.seq  # the frame that brought it, honestly counted
        if at < len(positions) - 1:  # at the end of the stream every open key is emitted at once
            assert 0 <= e.latency_frames <= limit
    if selector == "error" and bound < 1:  # short bounds are kept exactly, not by luck
        assert max(e.latency_frames for e, at in keys if at < len(positions) - 1) == limit


def test_the_refusal_names_the_least_bound_for_the_thesis_rule():
    positions, rate = at_rate(30)
    with pytest.raises(
        LatencyError, match=r"^--max-latency 0\.1 s is shorter than the thesis selector can keep at 30 Hz"
    ):
        KeyframeProcessor(WALK.skeleton, rate, "walk", ProcessorConfig(selector=ThesisParams(), max_latency=0.1))
    with pytest.raises(LatencyError, match=r"under|least is 0\.034 s"):
        KeyframeProcessor(WALK.skeleton, rate, "walk", ProcessorConfig(max_latency=0.02))


def test_keys_decided_before_the_first_model_have_no_cluster_yet():
    # at 0.05 s the first keys are committed long before the model's 0.5 s warm-up: cluster -1, no score
    events = frame_by_frame(WALK.positions, WALK.fps, ProcessorConfig(max_latency=0.05))
    early = [e for e, at in events if isinstance(e, KeyframeEvent) and at < 59]
    late = [e for e, at in events if isinstance(e, KeyframeEvent) and at > 80]
    assert early and all(e.cluster == -1 and e.score is None for e in early)
    assert late and all(e.cluster >= 0 for e in late)


@pytest.mark.parametrize("selector", ["error", "thesis"])
def test_candidates_leave_the_committed_keys_unchanged_and_precede_them(selector):
    config = ProcessorConfig(selector=params_of(selector), max_latency=0.25)
    plain = frame_by_frame(WALK.positions, WALK.fps, config)
    with_candidates = frame_by_frame(WALK.positions, WALK.fps, replace(config, candidates=CandidateConfig()))
    assert all(isinstance(e, KeyframeEvent) and e.candidate is None for e, _ in plain)
    committed = [(e, at) for e, at in with_candidates if isinstance(e, KeyframeEvent)]
    # the same keys, decided at the same frames, with the same fields but the candidate they confirm
    assert [(e.seq, e.cluster, e.score, e.segment_start, e.latency_frames, e.pose, at) for e, at in plain] == [
        (e.seq, e.cluster, e.score, e.segment_start, e.latency_frames, e.pose, at) for e, at in committed
    ]
    sent: dict[int, CandidateEvent] = {}
    settled: set[int] = set()
    for e, _ in with_candidates:
        if isinstance(e, CandidateEvent):
            assert e.id not in sent  # unique per stream
            sent[e.id] = e
        else:
            cid = e.candidate if isinstance(e, KeyframeEvent) else e.id
            assert cid in sent and cid not in settled  # refers to a candidate already sent, once
            settled.add(cid)
            if isinstance(e, KeyframeEvent):
                assert e.moved == e.seq - sent[cid].seq
            else:
                assert isinstance(e, RetractEvent) and e.seq >= sent[cid].seq - 8
    assert settled == set(sent)
