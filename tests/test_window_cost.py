"""The band's costs made in one compiled pass (stream.selection.window_cost.window_costs_into, with
numba) are numpy's bit for bit, whole rows or any run of columns, and the optimum with them gives
the same keys; the slab's factors and the prefix sums written in place are the sums they were."""

from __future__ import annotations

import numpy as np
import pytest
from optimum_reference import reference_path
from test_optimum import body, walk

import stream.selection.band as band_module
from replay.data import DEMO_CLIP
from stream import jit
from stream.selection.band import Band
from stream.selection.optimum import _flat, _spanned, optimal_path
from stream.selection.segment_cost import prefix_sums, summands
from stream.selection.window_cost import slab_factors, window_costs, window_costs_into

needs_numba = pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed (the fast extra)")


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint32 if a.dtype == np.float32 else np.uint64)


def demo() -> np.ndarray:
    return _spanned(_flat(body(DEMO_CLIP)))


@needs_numba
@pytest.mark.parametrize(
    "ends, w, columns", [(64, 300, (0, 300)), (40, 200, (17, 150)), (16, 5, (0, 5)), (7, 90, (89, 90))]
)
def test_the_compiled_sums_are_numpys_bit_for_bit(ends, w, columns):
    X = demo()
    f = slab_factors(X[: w + ends + 10])
    c0, c1 = columns
    e0 = w + 3
    want = window_costs(f, e0, e0 + ends, w, c0, c1).astype(np.float32)
    got = np.full((ends, c1 - c0), np.nan, dtype=np.float32)
    window_costs_into(f, e0, e0 + ends, w, c0, c1, got)
    assert np.array_equal(bits(got), bits(want))
    if c1 == w:
        assert np.all(got[:, -1] == 0.0)  # neighbours
    assert np.all(got >= 0.0)


@needs_numba
def test_a_band_of_compiled_sums_holds_numpys_numbers_and_the_optimum_its_keys(monkeypatch):
    p = walk(400, seed=3)
    X = _flat(p)
    first = np.maximum(np.arange(len(X)) - 120, 0)
    plain = Band(X, first, 1 << 30)
    monkeypatch.setattr(band_module, "COMPILED_PAIRS", 0)
    compiled = Band(X, first, 1 << 30)
    assert compiled.compiled and not plain.compiled
    for a, b in zip(plain.kept, compiled.kept):
        assert np.array_equal(bits(a), bits(b))
    counts = [2, 7, 30]
    path = optimal_path(p, max(counts), counts=counts)
    assert path.trace.band.compiled
    _, _, keys = reference_path(p, max(counts))
    for k in counts:
        assert np.array_equal(path.keys(k), keys(k)), k


def test_the_prefix_sums_written_in_place_are_the_cumulative_sums():
    X = demo()
    tau = np.arange(len(X), dtype=np.float64)
    for got, a in zip(prefix_sums(X, tau), summands(X, tau)):
        want = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
        assert got.shape == want.shape and np.array_equal(bits(got), bits(want))


def test_the_slabs_factors_are_the_sums_they_stand_for():
    x = demo()[:50]
    n, D = x.shape
    f = slab_factors(x)
    p = prefix_sums(x, np.arange(n, dtype=np.float64))
    t = np.arange(n, dtype=np.float64)[:, None]
    np.testing.assert_array_equal(f.left1[:, :D], x)
    np.testing.assert_array_equal(f.left1[:, D : 2 * D], t * x)
    np.testing.assert_array_equal(f.left1[:, 2 * D : 3 * D], p.ptx[:-1] - t * p.px[:-1])
    np.testing.assert_array_equal(
        f.left1[:, 3 * D :],
        np.c_[t, np.ones(n), np.einsum("nd,nd->n", p.ptx[:-1], x) - t[:, 0] * np.einsum("nd,nd->n", x, p.px[:-1])],
    )
    np.testing.assert_array_equal(f.right1[:, :D], -p.ptx[1:])
    np.testing.assert_array_equal(f.right1[:, 2 * D : 3 * D], -x)
    np.testing.assert_array_equal(f.right2[:n, :D], -2.0 * p.px[1:])
    np.testing.assert_array_equal(f.right2[n:], np.c_[x, np.zeros((n, 2))])
    np.testing.assert_array_equal(f.left2[:, D + 1], 2.0 * np.einsum("nd,nd->n", x, p.px[:-1]) - p.pxx[:-1])


@needs_numba
def test_blocks_of_compiled_sums_in_runs_of_chunks_give_the_kept_bands_keys(monkeypatch):
    """The band not kept, a block's chunks computed in runs into a wider array (the compiled pass
    writing into a view of it): the same keys and errors as numpy's band kept whole."""
    import stream.selection.optimum as optimum

    p = walk(2 * optimum.GRID_KEYS + 300, J=3, seed=11)
    kept = optimal_path(p, 2, counts=[2], to_end=False)
    monkeypatch.setattr(band_module, "COMPILED_PAIRS", 0)
    monkeypatch.setattr(optimum, "BAND_BYTES", 4096)
    monkeypatch.setattr(optimum, "CHUNK", 16)
    again = optimal_path(p, 2, counts=[2], to_end=False)
    assert again.trace.band.kept is None and again.trace.band.compiled and not kept.trace.band.compiled
    assert np.array_equal(again.keys(2), kept.keys(2)) and again.cost[2] == kept.cost[2]
