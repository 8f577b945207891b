"""The exact optimum for clips of any length (stream.selection.optimum): the costs of its band are
the direct sums, its pruning bound never passes a segment's cost, its keys and costs are those of
the full-table implementation it replaced (tests/optimum_reference.py) key for key on every shared
clip and on random ones, brute force agrees on tiny clips, and tracing back through recomputed
levels gives the same keys."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import ALL_FILES, DATA, needs_shared
from optimum_reference import reference_path

import stream.selection.optimum as optimum
from replay import load_motion
from replay.data import DEMO_CLIP
from stream.selection import priced
from stream.selection.band import Band
from stream.selection.optimum import _flat, optimal, optimal_path
from stream.selection.residual import Residual
from stream.selection.selectors import total_squared_error


def walk(T: int, J: int = 4, seed: int = 0) -> np.ndarray:
    return np.cumsum(np.random.default_rng(seed).normal(size=(T, J, 3)), axis=0) * 10.0 + 50.0


def body(path) -> np.ndarray:
    m = load_motion(path)
    return m.positions[:, ~m.skeleton.end_site]


def test_the_band_holds_the_direct_sums_and_the_bound_stays_under_them():
    p = body(DEMO_CLIP)[::3][:80]
    X = _flat(p)
    band = Band(X, np.zeros(len(X), dtype=np.intp), optimum.BAND_BYTES)  # every start of every end
    rows = {j: (C[j - j0], w) for (j0, j1, w), C in zip(band.blocks, band.kept) for j in range(j0, j1)}

    def cost(i, j):
        row, w = rows[j]
        return row[w - (j - i)]

    R = Residual(X)
    for i, j in [(0, 1), (0, 2), (5, 9), (3, 79), (40, 41), (10, 60)]:
        a = ((np.arange(i, j + 1) - i) / (j - i))[:, None]
        direct = ((X[i : j + 1] - (X[i] + a * (X[j] - X[i]))) ** 2).sum()
        assert cost(i, j) == pytest.approx(direct, rel=1e-6, abs=1e-4)  # float32, as the table was
    row, w = rows[5]
    assert row[w - 1] == 0.0 and np.isinf(row[: w - 5]).all()  # neighbours; nothing before frame 0
    i, j = np.triu_indices(len(X), 1)
    r, slack = R(i, j)
    costs = np.array([cost(a, b) for a, b in zip(i, j)])
    assert np.all(r - slack <= costs * (1 + 1e-6) + 1e-3)  # a line through the inner frames fits at least as well
    # and a segment's bound only grows as it takes in more frames
    for end in (30, 79):
        starts = np.arange(end)
        r_end, _ = R(starts, np.full(end, end))
        assert np.all(np.diff(r_end) <= 1e-6 * (r_end[0] + 1))


@pytest.mark.parametrize("T", [1, 2, 3, 6, 8])
def test_brute_force_on_tiny_clips(T):
    p = walk(T, J=2, seed=T)
    for k in range(1, T + 1):
        best = min(total_squared_error(p, c) for c in itertools.combinations(range(T), k))
        path = optimal_path(p, k, counts=[k])
        assert total_squared_error(p, path.keys(k)) == pytest.approx(best, rel=1e-9, abs=1e-9)
        assert path.cost[k] == pytest.approx(best, rel=1e-5, abs=1e-6)


def _same_as_the_table(p: np.ndarray, counts: list[int]) -> None:
    """The same keys; the costs those keys' errors in float64 (the table's were float32 sums, so
    they agree to its precision)."""
    cost, to_end, keys = reference_path(p, max(counts))
    path = optimal_path(p, max(counts), counts=counts)
    for k in counts:
        assert np.array_equal(path.keys(k), keys(k)), k
        assert np.array_equal(path.keys(k, to_end=True), keys(k, True)), k
        assert path.cost[k] == pytest.approx(total_squared_error(p, keys(k)), rel=1e-9, abs=1e-9)
        assert path.cost_to_end[k] == pytest.approx(total_squared_error(p, keys(k, True)), rel=1e-9, abs=1e-9)
        assert path.cost[k] == pytest.approx(cost[k], rel=2e-5, abs=1e-6)


@pytest.mark.parametrize("T,seed", [(40, 0), (300, 1), (1000, 2)])
def test_random_clips_give_the_tables_keys(T, seed):
    _same_as_the_table(walk(T, seed=seed), sorted({1, 2, T // 40 + 1, T // 20, T // 7, T // 3, T}))


def test_every_count_by_default_and_only_those_asked_otherwise():
    p = walk(120, seed=4)
    cost, _, keys = reference_path(p, 30)
    path = optimal_path(p, 30)
    assert path.counts == tuple(range(1, 31))
    np.testing.assert_allclose(path.cost[1:], cost[1:], rtol=2e-5)
    some = optimal_path(p, 30, counts=[6, 30])
    assert some.cost[6] == path.cost[6] and np.isnan(some.cost[7])
    with pytest.raises(ValueError, match="computed for 2 key counts, not for 7"):
        some.keys(7)
    assert np.array_equal(optimal(p, 6), keys(6))


def test_tracing_back_through_recomputed_levels_gives_the_same_keys(monkeypatch):
    monkeypatch.setattr(optimum, "BACK_POINTER_BYTES", 1000)  # keep every s-th level only
    p = walk(900, seed=5)
    counts = [3, 45, 120, 300]
    path = optimal_path(p, max(counts), counts=counts)
    assert path.trace.off is None and path.trace.every >= 2
    _same_as_the_table(p, counts)


def test_a_band_too_large_to_keep_is_recomputed_level_by_level_to_the_same_numbers(monkeypatch):
    p = walk(300, seed=6)
    counts = [3, 12, 40]
    kept = optimal_path(p, max(counts), counts=counts)
    assert kept.trace.band.kept is not None
    monkeypatch.setattr(optimum, "BAND_BYTES", 4096)  # no band kept: each level computes its rows
    monkeypatch.setattr(optimum, "BACK_POINTER_BYTES", 1000)  # and the trace recomputes levels too
    again = optimal_path(p, max(counts), counts=counts)
    assert again.trace.band.kept is None and again.trace.off is None
    for k in counts:
        assert np.array_equal(again.keys(k), kept.keys(k)) and again.cost[k] == kept.cost[k]
        assert np.array_equal(again.keys(k, to_end=True), kept.keys(k, to_end=True))


def test_the_demo_clip_gives_the_tables_keys():
    _same_as_the_table(body(DEMO_CLIP), [12, 24, 47])


@pytest.mark.slow
@needs_shared
@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: p.name)
def test_every_shared_clip_gives_the_tables_keys(path):
    p = body(path)
    T = len(p)
    _same_as_the_table(p, sorted({max(2, round(r * T)) for r in (0.025, 0.05, 0.1)}))


@pytest.mark.parametrize("T", [2, 3, 6, 11, 14])
def test_with_both_ends_held_brute_force_agrees_on_tiny_clips(T):
    """kfm export's keys: the least error among the key sets that hold the first and the last frame."""
    rng = np.random.default_rng(T)
    p = np.cumsum(rng.normal(size=(T, 4, 3)), axis=0)
    for k in range(2, T + 1):
        keys = optimal(p, k, ends=True)
        assert keys[0] == 0 and keys[-1] == T - 1 and len(keys) == k
        inner = itertools.combinations(range(1, T - 1), k - 2)
        best = min(total_squared_error(p, np.array([0, *c, T - 1])) for c in inner)
        assert total_squared_error(p, keys) == pytest.approx(best, rel=1e-9, abs=1e-9)
    assert list(optimal(p[:1], 3, ends=True)) == [0]


def test_few_keys_on_a_long_clip_are_bounded_by_keys_on_a_grid_and_still_the_tables():
    p = walk(2 * optimum.GRID_KEYS + 400, J=3, seed=7)
    for k in (2, 3, 9):
        _same_as_the_table(p, [k])


@pytest.mark.slow
@needs_shared
@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: p.name)
def test_every_shared_clip_gives_the_tables_keys_for_few_keys(path):
    """The counts a user asks for first, each alone: few keys (on the longer clips bounded by keys
    on a grid) look at the widest band."""
    p = body(path)
    for k in (2, 5, 10, 20, 50):
        _same_as_the_table(p, [min(k, len(p))])


def test_levels_recomputed_with_the_grids_bound_drop_the_same_states(monkeypatch):
    """Few keys on a long clip (the grid's bound, states dropped as the levels go): a band computed
    again at each level and back-pointers recomputed from every s-th level give the same keys."""
    p = walk(2 * optimum.GRID_KEYS + 200, J=3, seed=8)
    counts = [2, 7, 30]
    kept = optimal_path(p, max(counts), counts=counts)
    assert kept.trace.bounds is not None and kept.trace.low.max() > 0  # the second run, states dropped
    monkeypatch.setattr(optimum, "BAND_BYTES", 4096)
    monkeypatch.setattr(optimum, "BACK_POINTER_BYTES", 1000)
    again = optimal_path(p, max(counts), counts=counts)
    assert again.trace.band.kept is None and again.trace.off is None
    for k in counts:
        assert np.array_equal(again.keys(k), kept.keys(k)) and again.cost[k] == kept.cost[k]
        assert np.array_equal(again.keys(k, to_end=True), kept.keys(k, to_end=True))
    _same_as_the_table(p, counts)


@pytest.mark.parametrize("first", [False, True])
def test_levels_run_a_block_at_a_time_give_the_kept_bands_numbers(monkeypatch, first):
    """A band too large to keep beside back-pointers that fit: each block's costs computed once for
    every level (:func:`stream.selection.optimum._by_block`) give the same keys, errors and ends as
    the band kept whole."""
    p = walk(2 * optimum.GRID_KEYS + 300, J=3, seed=9)
    counts = [1, 2, 5, 16, 40]
    kept = optimal_path(p, max(counts), counts=counts, first=first)
    assert kept.trace.band.kept is not None
    calls = []
    by_block = optimum._by_block
    monkeypatch.setattr(optimum, "_by_block", lambda *a: calls.append(1) or by_block(*a))
    monkeypatch.setattr(optimum, "BAND_BYTES", 4096)
    again = optimal_path(p, max(counts), counts=counts, first=first)
    assert calls and again.trace.band.kept is None and again.trace.off is not None
    assert np.array_equal(again.cost[1:], kept.cost[1:], equal_nan=True)
    assert np.array_equal(again.cost_to_end[1:], kept.cost_to_end[1:], equal_nan=True)
    for k in counts:
        assert np.array_equal(again.keys(k), kept.keys(k))
        assert np.array_equal(again.keys(k, to_end=True), kept.keys(k, to_end=True))


def _pairs_computed(monkeypatch) -> list[int]:
    """Counts the band's costs computed, pair by pair, from now on."""
    computed = []
    costs = Band.costs

    def counted(self, j0, j1, w, c0=0, c1=None, out=None):
        computed.append((j1 - j0) * ((w if c1 is None else c1) - c0))
        return costs(self, j0, j1, w, c0, c1, out)

    monkeypatch.setattr(Band, "costs", counted)
    return computed


@pytest.mark.parametrize("first", [False, True])
def test_chunks_whose_sums_pass_the_bound_are_never_computed_and_the_keys_stay(monkeypatch, first):
    """Levels a block at a time leave out every chunk of columns whose least error below plus its
    residual floor passes the bound: fewer costs computed than the band holds, the same keys and
    errors as the band kept whole, and the table's."""
    p = walk(2 * optimum.GRID_KEYS + 300, J=3, seed=11)
    counts = [2]
    kept = optimal_path(p, max(counts), counts=counts, first=first)
    monkeypatch.setattr(optimum, "BAND_BYTES", 4096)
    monkeypatch.setattr(optimum, "CHUNK", 16)
    computed = _pairs_computed(monkeypatch)
    again = optimal_path(p, max(counts), counts=counts, first=first)
    assert again.trace.band.kept is None and 0 < sum(computed) < 0.75 * again.trace.band.pairs  # 0.53 here
    for k in counts:
        assert np.array_equal(again.keys(k), kept.keys(k)) and again.cost[k] == kept.cost[k]
        assert np.array_equal(again.keys(k, to_end=True), kept.keys(k, to_end=True))
    if not first:
        _same_as_the_table(p, counts)


def test_without_the_ends_variant_the_keys_are_the_same_and_the_ends_refused():
    p = walk(2 * optimum.GRID_KEYS + 300, J=3, seed=12)
    both = optimal_path(p, 4, counts=[4])
    anywhere = optimal_path(p, 4, counts=[4], to_end=False)
    assert np.array_equal(anywhere.keys(4), both.keys(4)) and anywhere.cost[4] == both.cost[4]
    assert np.isnan(anywhere.cost_to_end[4])
    with pytest.raises(ValueError, match="without the key sets that end at the last frame"):
        anywhere.keys(4, to_end=True)
    assert np.array_equal(optimal(p, 4), both.keys(4))


def test_keys_moved_near_the_grids_bound_the_optimum_closer(monkeypatch):
    """The grid's keys, moved, are real keys (so no less than the optimum's error) and no worse
    than the grid's own (on a coarse grid here, so that moving them finds better)."""
    from stream.selection import grid_bound
    from stream.selection.segment_cost import held, prefix_sums

    monkeypatch.setattr(grid_bound, "GRID_KEYS", 64)

    X = _flat(walk(3000, J=3, seed=13))
    T, j = len(X), np.arange(len(X))
    prefix = prefix_sums(X, np.arange(T, dtype=np.float64))
    head, tail = held(prefix, np.zeros(T, dtype=np.intp), j, X), held(prefix, j + 1, np.full(T, T), X)
    moved = grid_bound.grid_upper(X, prefix, head, tail, (2, 5), to_end=False)
    unmoved = grid_bound.grid_upper(X, prefix, head, tail, (2, 5), to_end=False, move=False)
    cost, _, _ = reference_path(X, 5)
    for k in (2, 5):
        assert cost[k] * (1 - 1e-6) <= moved[k] <= unmoved[k]
    assert moved[5] < unmoved[5]


@pytest.mark.slow
@needs_shared
def test_the_longest_shared_clip_a_block_at_a_time_gives_the_tables_keys(monkeypatch):
    """The shared set's longest clip with its band too large to keep (as a 36,000-frame take's is):
    chunks left out, the table's keys for few keys."""
    p = body(DATA / "bvh" / "cmu_13_29.bvh")
    monkeypatch.setattr(optimum, "BAND_BYTES", 1 << 20)
    computed = _pairs_computed(monkeypatch)
    for k in (2, 5, 10):
        computed.clear()
        path = optimal_path(p, k, counts=[k], to_end=False)
        assert path.trace.band.kept is None and sum(computed) < path.trace.band.pairs
        assert np.array_equal(path.keys(k), reference_path(p, k)[2](k)), k


def test_the_suffix_at_a_price_is_the_least_error_after_a_key_plus_the_keys_price():
    """Band.suffix: G(j) is, over every count r of further keys, the least error after key j
    with r keys (a programme over the dense table here) plus r times the price; so the error
    with r keys is never below G(j) - price r, which is what the levels drop states by."""
    from stream.selection.segment_cost import held, prefix_sums

    X = _flat(walk(40, J=2, seed=14))
    T, j = len(X), np.arange(len(X))
    band = Band(X, np.zeros(T, dtype=np.intp), optimum.BAND_BYTES)
    C = np.full((T, T), np.inf)
    for (j0, j1, w), rows in zip(band.blocks, band.kept):
        for t in range(j0, j1):
            s = np.arange(max(0, t - w), t)
            C[s, t] = rows[t - j0, s - t + w]
    tail = held(prefix_sums(X, j.astype(float)), j + 1, np.full(T, T), X)
    rest = [tail]  # rest[r][j]: the least error after key j with r more keys
    for _ in range(T):
        rest.append(np.min(C + rest[-1][None, :], axis=1))
    rest = np.array(rest)
    for price in (0.0, 50.0, 3e3, 1e6):
        G = band.suffix(tail, price)
        r = np.arange(len(rest))[:, None]
        assert G == pytest.approx(np.min(rest + price * r, axis=0), rel=1e-6, abs=1e-6)
        assert np.all(rest >= G - price * r - 1e-6 * (1 + np.abs(G)))


@pytest.mark.parametrize("T,counts", [(1500, [40]), (1200, [30, 90]), (800, [100, 160])])
def test_states_dropped_by_the_keys_price_leave_the_tables_keys(monkeypatch, T, counts):
    """Many keys: the first, narrow band gives a key's price; the second run drops the states that
    price says cannot be on a path within the bound (its levels look at fewer ends than without),
    and the keys are still the table's."""
    p = walk(T, J=3, seed=T)
    path = optimal_path(p, max(counts), counts=counts)
    assert path.trace.suffix is not None
    monkeypatch.setattr(optimum, "_suffix", lambda *a: None)
    unpriced = optimal_path(p, max(counts), counts=counts)
    ends = [sum(hi - lo for lo, hi in q.trace.ends.values()) for q in (path, unpriced)]
    assert ends[0] < 0.8 * ends[1], ends
    for k in counts:
        assert np.array_equal(path.keys(k), unpriced.keys(k)) and path.cost[k] == unpriced.cost[k]
    _same_as_the_table(p, counts)


@pytest.mark.skipif(not priced.AVAILABLE, reason="keys at a price are a compiled pass (numba)")
@pytest.mark.parametrize("T,counts,first", [(1500, [40], False), (1200, [30, 90], False), (900, [25], True)])
def test_keys_at_a_price_bound_the_optimum_and_leave_the_tables_keys(monkeypatch, T, counts, first):
    """Many keys on a long clip: the first bound from keys at a price (no programme on a first
    band) is real keys' error, no less than the optimum's, and the keys are the first band's way's
    and the table's."""
    p = walk(T, J=3, seed=T + 1)
    monkeypatch.setattr(optimum, "PRICED_FRAMES", 0)
    bounds = []
    priced_upper = optimum._priced_upper
    monkeypatch.setattr(optimum, "_priced_upper", lambda *a: bounds.append(priced_upper(*a)) or bounds[-1])
    path = optimal_path(p, max(counts), counts=counts, first=first)
    assert bounds and bounds[0] is not None
    for k in counts:
        assert bounds[0][0][k] >= max(path.cost[k], path.cost_to_end[k]) * (1 - 1e-9)
    monkeypatch.setattr(priced, "AVAILABLE", False)
    banded = optimal_path(p, max(counts), counts=counts, first=first)
    for k in counts:
        assert np.array_equal(path.keys(k), banded.keys(k)) and path.cost[k] == banded.cost[k]
        assert np.array_equal(path.keys(k, to_end=True), banded.keys(k, to_end=True))
    if not first:
        _same_as_the_table(p, counts)


@pytest.mark.skipif(not priced.AVAILABLE, reason="keys at a price are a compiled pass (numba)")
def test_keys_at_a_price_come_in_the_count_asked():
    """The price is searched for until the count is the one asked (or the nearest above, keys
    dropped to it): k sorted keys, whatever k."""
    from stream.selection.segment_cost import held, prefix_sums

    X = _flat(walk(600, J=2, seed=15))
    T, j = len(X), np.arange(len(X))
    px = prefix_sums(X, j.astype(float))
    head, tail = held(px, np.zeros(T, dtype=np.intp), j, X), held(px, j + 1, np.full(T, T), X)
    band = Band(X, np.maximum(j - 60, 0), optimum.BAND_BYTES)
    for k in (2, 3, 10, 47, 100, 250):
        keys, price = priced.priced_keys(band, head, tail, k)
        assert len(keys) == k and np.all(np.diff(keys) > 0) and price > 0
