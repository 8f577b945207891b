"""The contracts: every registered method, and the live processor with every live selector, through the
same checks."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from replay import load_motion
from replay.data import DEMO_CLIP
from stream import KeyframeProcessor, ProcessorConfig
from stream.live.config import ModelConfig
from stream.live.selector import LIVE_SELECTORS, params_of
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


def _strip(events) -> list[dict]:
    return [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in events]


@pytest.mark.parametrize("selector", list(LIVE_SELECTORS))
def test_every_live_selector_is_deterministic_untouching_batching_independent_and_its_config_pickles(walk, selector):
    m, _ = walk
    config = ProcessorConfig(selector=params_of(selector), model=ModelConfig(seed=3))
    shipped = pickle.loads(pickle.dumps(config))  # a config crosses process boundaries (batch runs) as it is
    assert shipped == config
    before = m.positions.copy()
    whole = KeyframeProcessor(m.skeleton, m.fps, "walk", config)
    a = whole.learn_many(m.positions) + whole.flush()
    np.testing.assert_array_equal(m.positions, before)  # the input is not touched
    again = KeyframeProcessor(m.skeleton, m.fps, "walk", shipped)
    assert _strip(again.learn_many(m.positions) + again.flush()) == _strip(a) and len(a) >= 3
    parts = KeyframeProcessor(m.skeleton, m.fps, "walk", config)
    cuts = np.sort(np.random.default_rng(7).choice(np.arange(1, m.n_frames), 40, replace=False))
    b = []
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, m.n_frames]):
        b += parts.learn_many(m.positions[lo:hi])
    assert _strip(b + parts.flush()) == _strip(a)  # in one call or in 41 uneven pieces: the same events
