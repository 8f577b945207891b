"""Property tests of the live core (hypothesis): whatever the rate, the bound, the clip's length, the frames
lost, late or repeated, the batching, the candidates, the selector and its commit rule, the monitor

- raises nothing and counts no processing error;
- emits every key within its bound (``floor(bound x fps)`` frames; where frames were lost before the
  deadline, by at most the frames lost and one sample more), or refuses the bound in one line naming the
  least, which is then kept;
- gives the same events however the frames are batched (one call; calls of any size, with runs sent as
  batched messages);
- settles every candidate exactly once (confirmed by its key, or retracted), after it was announced;
- counts the lost frames as ``gaps`` and the late and repeated ones as ``late``, exactly.

The frames are the shipped CMU walk (tiled and offset for long or odd clips), declared at the drawn rate.
``make test`` runs a fast sample; ``make test-slow`` a wide one (longer clips, more examples).
The keyer's own invariant is checked apart, on random walks: no sample it keeps is left off every live
path (the state that once made the end of a stream emit keys committed long before).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np
import pytest
from conftest import HYPOTHESIS
from hypothesis import given, settings
from hypothesis import strategies as st

from replay import load_motion
from replay.data import DEMO_CLIP
from replay.wire import EndMessage, FrameMessage, FramesMessage, SkeletonMessage, skeleton_header
from stream.live.config import CandidateConfig, ProcessorConfig
from stream.live.events import CandidateEvent, KeyframeEvent, RetractEvent
from stream.live.keyer import Keyer
from stream.live.model import InlineFitter
from stream.live.monitor import Monitor
from stream.live.selector import ErrorParams, LatencyError, params_of

WALK = load_motion(DEMO_CLIP)
FRAMES = WALK.positions.astype(np.float32)  # (471, 38, 3)
RATES = [24.0, 25.0, 29.97, 30.0, 50.0, 60.0, 100.0, 120.0, 240.0]


@dataclass(frozen=True)
class Case:
    """One drawn stream: its rate, config, the seqs in arrival order (lost, late and repeated ones
    included) and the cuts that batch them."""

    fps: float
    config: ProcessorConfig
    start: int  # first frame of the walk the clip starts at
    arrivals: tuple[int, ...]  # seq of each frame as it arrives
    cuts: tuple[int, ...]  # handle() calls end after these arrivals
    runs: bool  # consecutive frames within a call go as one batched message


def least_bound(config: ProcessorConfig, fps: float) -> float:
    return config.kind.least_latency(config.selector, fps, config.model.k) / fps


@st.composite
def cases(draw, longest: int) -> Case:
    fps = draw(st.one_of(st.sampled_from(RATES), st.floats(10.0, 300.0).map(lambda f: round(f, 3))))
    selector = draw(st.sampled_from(["error", "thesis"]))
    params = params_of(selector)
    if selector == "error":
        params = ErrorParams(commit_rule=draw(st.sampled_from(["open", "newest"])))
    candidates = CandidateConfig() if draw(st.booleans()) else None
    base = ProcessorConfig(selector=params, candidates=candidates)
    least = least_bound(base, fps)
    bound = draw(
        st.one_of(
            st.just(least),  # the least the rate allows
            st.integers(1, 60).map(lambda i: i / 20),  # the fine grid, 0.05 to 3 s
            st.floats(1.0 / fps, 2.5),  # anywhere, not a multiple of the sample stride
        )
    )
    config = replace(base, max_latency=float(bound))
    n = draw(st.integers(1, longest))
    seqs = list(range(n))
    if n > 2 and draw(st.booleans()):  # lost frames: a few gaps of drawn lengths
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(1, len(seqs) - 1))
            length = draw(st.integers(1, 40))
            seqs = seqs[:at] + seqs[at + length :]
            if len(seqs) < 2:
                break
    arrivals = list(seqs)
    if len(arrivals) > 3 and draw(st.booleans()):  # late and repeated frames: an older seq arrives again
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(2, len(arrivals) - 1))
            arrivals.insert(at, arrivals[draw(st.integers(0, at - 1))])
    k = draw(st.integers(0, min(len(arrivals) - 1, 12)))
    cuts = sorted(set(draw(st.lists(st.integers(1, max(len(arrivals) - 1, 1)), min_size=k, max_size=k))))
    return Case(fps, config, draw(st.integers(0, len(FRAMES) - 1)), tuple(arrivals), tuple(cuts), draw(st.booleans()))


def monitor_run(case: Case, batched: bool):
    """Feed ``case`` to a monitor: in one call (``batched`` False) or cut as drawn; its events and counts."""
    m = Monitor(case.config, fitter=InlineFitter())
    header = skeleton_header("s", 1, WALK.skeleton, case.fps, WALK.unit, WALK.metres_per_unit)
    sk = SkeletonMessage("s", 1, header["skeleton_id"], case.fps, WALK.unit, WALK.metres_per_unit, WALK.skeleton)
    events = m.handle([(sk, 0.0)]).events
    frames = [FRAMES[(case.start + s) % len(FRAMES)] for s in case.arrivals]
    cuts = case.cuts if batched else ()
    for lo, hi in zip((0, *cuts), (*cuts, len(frames))):
        items: list = []
        i = lo
        while i < hi:  # a run of consecutive seqs goes as one batched message, when the case says so
            j = i + 1
            if batched and case.runs:
                while j < hi and case.arrivals[j] == case.arrivals[j - 1] + 1:
                    j += 1
            seq = case.arrivals[i]
            if j - i == 1:
                items.append((FrameMessage("s", 1, seq, seq / case.fps, sk.skeleton_id, frames[i]), 0.0))
            else:
                block = np.stack(frames[i:j])
                items.append((FramesMessage("s", 1, seq, seq / case.fps, case.fps, sk.skeleton_id, block), 0.0))
            i = j
        events += m.handle(items).events
    events += m.handle([(EndMessage("s", 1, max(case.arrivals)), 0.0)]).events
    return events, m.counts


def strip(events):
    return [{k: v for k, v in e.to_json().items() if k not in ("latency_ms", "arrival")} for e in events]


def check(case: Case) -> None:
    try:
        ProcessorConfig.frames(case.config, case.fps)
    except LatencyError as e:  # refused in one line naming the least, which is then kept
        assert "\n" not in str(e) and f"at {case.fps:g} Hz" in str(e)
        least = float(re.search(r"the least is ([\d.]+) s", str(e)).group(1))
        assert least > case.config.max_latency
        ProcessorConfig.frames(replace(case.config, max_latency=least), case.fps)
        return
    whole, counts = monitor_run(case, batched=False)
    assert counts.errors == 0 and counts.restarts == 0
    processed = sorted(set(case.arrivals))
    assert counts.late == len(case.arrivals) - len(processed)
    assert counts.gaps == processed[-1] - processed[0] + 1 - len(processed)
    # batching changes nothing
    cut, _ = monitor_run(case, batched=True)
    assert strip(cut) == strip(whole)
    # every key within its bound
    limit = int(case.config.max_latency * case.fps + 1e-9)
    arrived = set(processed)
    stride = max(int(round(case.fps / 30.0)), 1)
    keys = [e for e in whole if isinstance(e, KeyframeEvent)]
    # the thesis rule needs a model, fitted on at least k frames: a shorter stream has no clusters, no keys
    assert keys or (case.config.selector.name == "thesis" and len(processed) < case.config.model.k)
    assert [e.seq for e in keys] == sorted({e.seq for e in keys})
    for e in keys:
        assert e.seq in arrived and e.latency_frames >= 0
        lost = sum(1 for f in range(e.seq + 1, e.seq + e.latency_frames) if f not in arrived)
        if lost == 0:
            assert e.latency_frames <= limit, (e.seq, e.latency_frames, limit)
        else:  # frames lost before the deadline: the next frame that arrives decides
            assert e.latency_frames <= limit + lost + stride, (e.seq, e.latency_frames, limit, lost)
    # every candidate settled exactly once, after it was announced
    announced: dict[int, CandidateEvent] = {}
    settled: set[int] = set()
    for e in whole:
        if isinstance(e, CandidateEvent):
            assert e.id not in announced
            announced[e.id] = e
        elif isinstance(e, RetractEvent) or (isinstance(e, KeyframeEvent) and e.candidate is not None):
            cid = e.id if isinstance(e, RetractEvent) else e.candidate
            assert cid in announced and cid not in settled
            settled.add(cid)
    assert settled == set(announced)
    if case.config.candidates is not None:
        assert all(e.candidate is not None for e in keys)
    else:
        assert not announced


@settings(max_examples=100, **HYPOTHESIS)
@given(cases(longest=700))
def test_the_live_core_keeps_its_promises_on_any_stream(case):
    check(case)


@pytest.mark.slow
@settings(max_examples=500, **HYPOTHESIS)
@given(cases(longest=4000))
def test_the_live_core_keeps_its_promises_on_any_stream_wide(case):
    check(case)


# -- the keyer alone ------------------------------------------------------------------------------------


def keyer_check(seed: int, n: int, commit: int, cost: float, rule: str, stride: int, cuts: list[int]) -> None:
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(size=(n, 6)), axis=0)
    commit *= stride  # as the error selector makes it: a multiple of its stride
    seq = np.arange(n) * stride
    keyers = [Keyer(6, cost, commit, 4 * commit + 1, cost / 30, rule) for _ in range(2)]
    outs = []
    for keyer, parts in zip(keyers, ([0, n], [0, *sorted(set(c % n for c in cuts)), n])):
        keys = []
        for lo, hi in zip(parts[:-1], parts[1:]):
            if hi > lo:
                keys += keyer.push(x[lo:hi], seq[lo:hi]).keys
        live = keys[-1][0] if keys else -1
        end = keyer.flush().keys
        # the end of the stream emits only keys after the last committed one, within the bound
        assert all(key > live and decided - key <= commit for key, decided in end), (keys[-3:], end[:3])
        assert all(0 <= decided - key <= commit for key, decided in keys)
        outs.append(keys + end)
    assert outs[0] == outs[1]  # batching changes nothing


@settings(max_examples=400, **HYPOTHESIS)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 300),
    st.integers(1, 12),
    st.floats(0.01, 100.0),
    st.sampled_from(["open", "newest"]),
    st.integers(1, 4),
    st.lists(st.integers(0, 300), max_size=6),
)
def test_the_keyer_never_ends_a_stream_on_a_dead_path(seed, n, commit, cost, rule, stride, cuts):
    keyer_check(seed, n, commit, cost, rule, stride, cuts)


def test_the_keyer_state_found_in_the_shared_set_sweep():
    """The smallest random walk hypothesis found for the bug: 141 samples, commit after 11, open rule."""
    keyer_check(29314, 141, 11, 37.0, "open", 1, [])
