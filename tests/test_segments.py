"""The causal segmenter: batching never changes the result, latency is bounded, segments tile the stream."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stream.live.segments import Segmenter


def run(seq, labels, scores, cuts, persist, latency):
    seg = Segmenter(persist, latency)
    out = []
    bounds = [0] + sorted(set(cuts)) + [len(seq)]
    for a, b in zip(bounds, bounds[1:]):
        out += seg.push(seq[a:b], labels[a:b], scores[a:b])
    out += seg.flush(int(seq[-1]))
    return [(c.seq, None if np.isnan(c.score) else c.score, c.cluster, c.start, c.end, c.decided) for c in out], out


streams = st.integers(1, 200).flatmap(
    lambda n: st.tuples(
        st.lists(st.integers(1, 3), min_size=n, max_size=n),  # seq steps (gaps of 1-2 frames)
        st.lists(st.integers(0, 3), min_size=n, max_size=n),
        st.lists(st.one_of(st.floats(-1, 1), st.just(float("nan"))), min_size=n, max_size=n),
        st.lists(st.integers(0, n), max_size=8),
    )
)


@settings(max_examples=300, deadline=None)
@given(stream=streams, persist=st.integers(1, 5), latency=st.integers(2, 40))
def test_segments(stream, persist, latency):
    latency = max(latency, persist + 1)
    steps, labels, scores, cuts = stream
    seq = np.cumsum(steps)
    labels, scores = np.array(labels), np.array(scores)
    key, whole = run(seq, labels, scores, [], persist, latency)
    assert run(seq, labels, scores, cuts, persist, latency)[0] == key  # batching changes nothing
    owner = {}
    for c in whole:
        assert c.start <= c.seq <= c.end and c.seq in set(seq.tolist())
        # decided by the first frame received at or past start + latency - 1 (the end, if none)
        late = seq[seq >= c.start + latency - 1]
        assert c.decided <= (late[0] if len(late) else seq[-1])
        frames = [s for s in seq if c.start <= s <= c.end]
        for s in frames:
            assert s not in owner
            owner[s] = c
        finite = [scores[list(seq).index(s)] for s in frames if not np.isnan(scores[list(seq).index(s)])]
        if finite:
            assert c.score == min(finite)
    assert set(owner) == set(seq.tolist())  # every frame in exactly one segment
    assert [c.start for c in whole] == sorted(c.start for c in whole)
