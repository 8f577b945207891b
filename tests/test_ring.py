"""The frame ring against a plain list of every frame put: what it holds, where, after any run of
puts (chunks shorter or longer than the ring, wrapping round it or not, with lost frames between)."""

from __future__ import annotations

import numpy as np
from conftest import HYPOTHESIS
from hypothesis import given, settings
from hypothesis import strategies as st

from stream.live.ring import FrameRing

J = 3


@st.composite
def puts(draw):
    """A ring's size and its puts: each a chunk of frames, and the seq steps within it (1: the next
    frame; more: frames lost before it)."""
    size = draw(st.integers(1, 12))
    chunks = draw(st.lists(st.lists(st.integers(1, 5), min_size=1, max_size=2 * size + 3), min_size=1, max_size=12))
    return size, chunks


@settings(max_examples=300, **HYPOTHESIS)
@given(puts())
def test_the_ring_holds_the_last_frames_put_whatever_the_chunks(case):
    size, chunks = case
    ring = FrameRing(size, J, rotations=True)
    put: list[int] = []  # every seq put, in order
    seq = -1
    for steps in chunks:
        seqs = seq + np.cumsum(steps)
        seq = int(seqs[-1])
        n = len(seqs)
        positions = seqs[:, None, None] + np.arange(3 * J, dtype=np.float32).reshape(1, J, 3)
        rotations = -seqs[:, None, None] - np.arange(4 * J, dtype=np.float32).reshape(1, J, 4)
        ring.put(seqs, positions.astype(np.float32), seqs / 10.0, rotations.astype(np.float32))
        put += seqs.tolist()
        held = np.array(put[-size:])
        slots = ring.slots(held)
        # the i-th frame put is in slot i % size, found by its seq
        assert slots.tolist() == [i % size for i in range(len(put) - len(held), len(put))]
        assert ring.seq[slots].tolist() == held.tolist()
        assert np.array_equal(ring.positions[slots], held[:, None, None] + np.arange(3 * J).reshape(1, J, 3))
        assert np.array_equal(ring.rotations[slots], -held[:, None, None] - np.arange(4 * J).reshape(1, J, 4))
        assert np.array_equal(ring.arrival[slots], held / 10.0)
        assert (ring.label[slots] == -1).all() and np.isnan(ring.score[slots]).all()
        assert all(ring.holds(s) for s in held.tolist())
        assert not any(ring.holds(s) for s in put[:-size])
        assert n  # a chunk is never empty here: an empty put is a no-op (below)
    before = ring.seq.copy()
    ring.put(np.zeros(0, dtype=np.int64), np.zeros((0, J, 3), np.float32), np.zeros(0))
    assert np.array_equal(ring.seq, before)
