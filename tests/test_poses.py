"""The events' poses against ``np.round`` row by row, bit for bit (signed zeros included): any
values float32 holds within the wire's bounds, any joints, any frames, with and without rotations."""

from __future__ import annotations

import numpy as np
from conftest import HYPOTHESIS
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from replay.limits import MAX_VALUE
from stream.live.poses import event_poses

EDGES = (0.0, -0.0, 1e-5, -4.99995e-5, 0.5e-4, 2.5e-7, 0.00015)  # near halves of the last decimal
floats = st.floats(-MAX_VALUE, MAX_VALUE, width=32) | st.sampled_from([float(np.float32(v)) for v in EDGES])


def rounded(frames: np.ndarray, slots: list[int], decimals: int) -> list:
    """What the events carried before: each frame in float64, ``np.round`` to ``decimals``, as tuples."""
    return [tuple(map(tuple, f)) for f in frames[slots].astype(float).round(decimals).tolist()]


def bits(pose) -> list[int]:
    return np.array(pose, dtype=np.float64).view(np.uint64).ravel().tolist()


@settings(max_examples=200, **HYPOTHESIS)
@given(st.data(), st.integers(1, 40), st.integers(1, 9), st.booleans())
def test_poses_are_np_round_of_each_frame_to_the_bit(data, joints, n, with_rotations):
    positions = data.draw(hnp.arrays(np.float32, (n, joints, 3), elements=floats))
    rotations = data.draw(hnp.arrays(np.float32, (n, joints, 4), elements=floats)) if with_rotations else None
    slots = data.draw(st.lists(st.integers(0, n - 1), max_size=6))
    got = event_poses(positions, rotations, slots)
    assert len(got) == len(slots)
    want_p = rounded(positions, slots, 4)
    want_q = rounded(rotations, slots, 6) if with_rotations else [None] * len(slots)
    for (pose, rots), p, q in zip(got, want_p, want_q):
        assert type(pose) is tuple and all(type(r) is tuple and len(r) == 3 for r in pose)
        assert len(pose) == joints and bits(pose) == bits(p)
        if q is None:
            assert rots is None
        else:
            assert len(rots) == joints and all(len(r) == 4 for r in rots) and bits(rots) == bits(q)


def test_a_negative_value_rounded_to_zero_keeps_its_sign():
    ((pose, rots),) = event_poses(np.full((1, 1, 3), -1e-5, np.float32), np.full((1, 1, 4), -1e-7, np.float32), [0])
    assert str(pose[0][0]) == "-0.0" and str(rots[0][0]) == "-0.0"
