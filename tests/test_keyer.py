"""The online least-error keyer: exact without a delay bound, near it with one, batching-free."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DATA, needs_shared, require_shared

from replay import load_motion
from stream import KeyframeProcessor, ProcessorConfig
from stream.live.keyer import Keyer
from stream.live.selector import key_price
from stream.selection.selectors import optimal_path, total_squared_error, uniform


@pytest.fixture(scope="module")
def slash():
    require_shared()
    m = load_motion(DATA / "bvh" / "bandai_1_slash_normal_001.bvh")
    return m, m.positions[:, ~m.skeleton.end_site]


def run(p, key_cost, commit_after, max_span, cuts=None, stride=1, group=1):
    k = Keyer(p.shape[1] * 3, key_cost, commit_after, max_span, stride, group)
    x, seq = p.reshape(len(p), -1), np.arange(len(p))
    out = []
    for lo, hi in zip(*(cuts or ([0], [len(p)]))):
        out += k.push(x[lo:hi], seq[lo:hi])
    return out + k.flush()


@needs_shared
def test_without_a_delay_bound_it_is_the_exact_optimum_for_its_count(slash):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    keys = np.array([s for s, _ in run(p, lam, len(p), len(p) + 1)])
    path = optimal_path(p, len(keys))
    assert 10 < len(keys) < 100 and keys[-1] == len(p) - 1
    # the Lagrangian solution is the exact optimum, for the count it reaches, of the key sets
    # that end at the last frame (the keyer's end of stream), up to float32 rounding in the table
    k = len(keys)
    assert total_squared_error(p, keys) == pytest.approx(path.cost_to_end[k], rel=1e-6)
    assert path.cost[k] <= path.cost_to_end[k]


@needs_shared
def test_a_delay_bound_costs_little_and_is_kept(slash):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    bound = int(0.5 * m.fps)
    out = run(p, lam, bound, 2 * int(m.fps), stride=2, group=3)
    keys = np.array([s for s, _ in out])
    assert np.all(np.diff(keys) > 0) and keys[-1] == len(p) - 1
    assert np.all(keys[:-1] % 2 == 0)  # candidates: every second frame, and the last
    assert max(d - s for s, d in out) <= bound + 2 - 1 + 3
    k = len(keys)
    opt = optimal_path(p, k).cost[k]
    sse = total_squared_error(p, keys)
    assert sse <= 1.2**2 * opt  # measured 1.04 in RMSE
    assert sse < total_squared_error(p, uniform(p, k))


@needs_shared
@pytest.mark.parametrize("stride,group", [(1, 1), (2, 4)])
def test_batching_does_not_change_keys(slash, stride, group):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    whole = run(p, lam, 30, 60, stride=stride, group=group)
    cuts = np.sort(np.random.default_rng(0).choice(np.arange(1, len(p)), 50, replace=False))
    parts = run(p, lam, 30, 60, (np.r_[0, cuts], np.r_[cuts, len(p)]), stride=stride, group=group)
    ones = run(p, lam, 30, 60, (np.arange(len(p)), np.arange(1, len(p) + 1)), stride=stride, group=group)
    assert whole == parts == ones and len(whole) > 10


def test_lost_frames_are_placed_by_seq():
    # a straight line at constant speed, every third frame lost: one segment is exact
    t = np.arange(0, 90, 3)
    x = np.stack([t * 1.0, t * 0.5, np.zeros_like(t, dtype=float)], axis=1)
    k = Keyer(3, key_cost=1.0, commit_after=20, max_span=200)
    out = k.push(x, t) + k.flush()
    assert [s for s, _ in out] == [0, 87]


def test_bad_parameters():
    with pytest.raises(ValueError, match="max_span > commit_after"):
        Keyer(3, 1.0, 10, 10)
    with pytest.raises(ValueError, match="key_cost"):
        Keyer(3, 0.0, 10, 20)


@needs_shared
def test_processor_selectors(slash):
    m, p = slash
    events = {}
    for selector in ("error", "thesis"):
        c = ProcessorConfig(selector=selector)
        proc = KeyframeProcessor(m.skeleton, m.fps, config=c)
        events[selector] = proc.learn_many(m.positions) + proc.flush()
        for e in events[selector]:
            assert e.segment_start <= e.seq <= e.segment_end
            assert 1 <= e.latency_frames <= round(c.max_latency * m.fps)
    keys = np.array([e.seq for e in events["error"]])
    assert total_squared_error(p, keys) < 1.1**2 * optimal_path(p, len(keys)).cost[len(keys)]
    thesis = np.unique([e.seq for e in events["thesis"]])
    assert total_squared_error(p, thesis) > 1.5**2 * optimal_path(p, len(thesis)).cost[len(thesis)]
    with pytest.raises(ValueError, match="unknown selector"):
        ProcessorConfig(selector="best")


@needs_shared
def test_a_long_gap_does_not_stall_it(slash):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    seq = np.r_[np.arange(0, 150), np.arange(300, len(p))]  # 5 s of frames lost
    k = Keyer(p.shape[1] * 3, lam, 15, 60)
    out = k.push(p[seq].reshape(len(seq), -1), seq) + k.flush()
    keys = np.array([s for s, _ in out])
    assert np.all(np.diff(keys) > 0) and set(keys) <= set(seq)
    assert (keys > 300).sum() > 5 and keys[-1] == len(p) - 1  # it goes on after the gap
    late = [d - s for s, d in out if s >= 300]
    assert max(late) <= 15 + 1  # away from the gap the bound (commit_after + stride - 1 + group) holds again
