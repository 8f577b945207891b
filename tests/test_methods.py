"""The method registry: every registered selector through the same checks."""

from __future__ import annotations

import numpy as np
import pytest

from replay import load_motion
from replay.data import DEMO_CLIP
from stream.methods import REGISTRY, Method, get, register


@pytest.fixture(scope="module")
def walk():
    m = load_motion(DEMO_CLIP)
    return m, np.flatnonzero(~m.skeleton.end_site)


@pytest.mark.parametrize("name", list(REGISTRY))
def test_every_method_gives_sorted_distinct_keys_in_range_the_same_each_time(walk, name):
    m, joints = walk
    before = m.positions.copy()
    keys = get(name).pick(m, 8, joints, None)
    again = get(name).pick(m, 8, joints, None)
    assert keys.dtype.kind == "i" and len(keys) >= 1
    assert (np.diff(keys) > 0).all() and 0 <= keys[0] and keys[-1] < m.n_frames
    np.testing.assert_array_equal(keys, again)  # deterministic (the seeded ones by their seed)
    np.testing.assert_array_equal(m.positions, before)  # the input is not touched
    if not get(name).live:
        assert len(keys) == 8


def test_a_name_is_registered_once_and_unknown_names_are_listed():
    with pytest.raises(ValueError, match="registered already"):
        register(Method("uniform", lambda m, k, j, c: np.arange(k)))
    with pytest.raises(ValueError, match="unknown method 'best'; expected one of optimal, uniform"):
        get("best")
