"""Reference selectors against brute force, and the coverage metric."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import DATA, needs_shared, require_shared

from replay import load_motion
from stream.evaluation.metrics import coverage
from stream.selection.selectors import (
    chord_distance,
    greedy,
    minimax,
    optimal,
    optimal_path,
    total_squared_error,
    uniform,
)


@pytest.fixture(scope="module")
def kick():
    require_shared()
    m = load_motion(DATA / "bvh" / "bandai_1_kick_normal_001.bvh")
    return m.positions[:, ~m.skeleton.end_site]


def walk(T, J=3, seed=0):
    return np.cumsum(np.random.default_rng(seed).normal(size=(T, J, 3)), axis=0) * 10.0 + 50.0


@pytest.mark.parametrize("T,k,seed", [(9, 1, 0), (10, 2, 1), (11, 3, 2), (12, 4, 3), (12, 5, 4), (10, 10, 5)])
def test_optimal_is_the_brute_force_optimum(T, k, seed):
    p = walk(T, seed=seed)
    best = min(total_squared_error(p, c) for c in itertools.combinations(range(T), k))
    keys = optimal(p, k)
    assert len(keys) == k and np.all(np.diff(keys) > 0)
    assert total_squared_error(p, keys) == pytest.approx(best, rel=1e-9, abs=1e-9)
    # with the last frame a key
    best_end = min(total_squared_error(p, (*c, T - 1)) for c in itertools.combinations(range(T - 1), k - 1))
    path = optimal_path(p, k)
    end = path.keys(k, to_end=True)
    assert end[-1] == T - 1 and len(end) == k
    assert total_squared_error(p, end) == pytest.approx(best_end, rel=1e-6)
    assert path.cost_to_end[k] == pytest.approx(best_end, rel=1e-6)


@needs_shared
def test_optimal_on_real_motion_against_brute_force(kick):
    p = kick[100:300:20]  # ten frames of a real kick, every joint
    for k in (2, 3, 4):
        best = min(total_squared_error(p, c) for c in itertools.combinations(range(len(p)), k))
        assert total_squared_error(p, optimal(p, k)) == pytest.approx(best, rel=1e-9)


@needs_shared
def test_one_table_gives_every_count(kick):
    p = kick[::2]
    path = optimal_path(p, 40)
    costs = path.cost[1:]
    assert np.all(np.diff(costs) <= 1e-6 * costs[0])  # one more key never hurts
    for k in (1, 2, 7, 23, 40):
        keys = path.keys(k)
        assert len(keys) == k
        assert total_squared_error(p, keys) == pytest.approx(path.cost[k], rel=1e-5)
    # no other selector beats it
    for k in (5, 12, 30):
        opt = path.cost[k]
        for keys in (uniform(p, k), greedy(p, k), minimax(p, k)):
            assert total_squared_error(p, keys) >= opt * (1 - 1e-6)


def test_uniform_exact():
    assert uniform(np.zeros((11, 2, 3)), 3).tolist() == [0, 5, 10]  # the (positions, k) of every selector
    assert uniform(11, 3).tolist() == [0, 5, 10]
    assert uniform(10, 4).tolist() == [0, 3, 6, 9]
    assert uniform(5, 9).tolist() == [0, 1, 2, 3, 4]
    assert uniform(7, 1).tolist() == [3]
    with pytest.raises(ValueError):
        uniform(0, 3)


def test_greedy_finds_the_corners_of_a_polyline():
    corners = np.array([[0, 0, 0], [10, 0, 0], [10, 8, 0], [0, 8, 3]], float)
    t = np.linspace(0, 3, 31)  # corners at frames 0, 10, 20, 30
    p = np.stack([np.interp(t, [0, 1, 2, 3], corners[:, c]) for c in range(3)], axis=1)[:, None, :]
    assert greedy(p, 4).tolist() == [0, 10, 20, 30]
    assert total_squared_error(p, greedy(p, 4)) == pytest.approx(0.0, abs=1e-18)
    assert optimal(p, 4).tolist() == [0, 10, 20, 30]


def test_chord_distance_clamps_to_the_segment():
    X = np.array([[0.0, 0], [5, 3], [12, 0], [10, 0]])
    np.testing.assert_allclose(chord_distance(X, 0, 3), [3.0, 2.0])  # (12, 0) is 2 past the end


@pytest.mark.parametrize("T,k,seed", [(9, 3, 0), (10, 4, 1), (11, 5, 2)])
def test_minimax_is_the_brute_force_minimax(T, k, seed):
    p = walk(T, seed=seed)
    X = p.reshape(T, -1) - p.reshape(T, -1).mean(axis=0)

    def worst(keys):
        return max((chord_distance(X, a, b).max(initial=0.0) for a, b in zip(keys[:-1], keys[1:])), default=0.0)

    best = min(worst((0, *c, T - 1)) for c in itertools.combinations(range(1, T - 1), k - 2))
    keys = minimax(p, k)
    assert keys[0] == 0 and keys[-1] == T - 1 and len(keys) == k
    assert worst(keys) == pytest.approx(best, rel=1e-12)


def test_coverage_exact_and_root_relative():
    p = np.zeros((4, 2, 3))
    p[:, 1, 0] = [1, 2, 3, 4]  # joint 1 moves away from the root along x
    dist, nearest = coverage(p, [0, 3], root=0)
    np.testing.assert_allclose(dist, [0, 0.5, 0.5, 0])  # mean over 2 joints of |1|, |1|
    assert nearest.tolist() == [0, 0, 1, 1]
    moved = p + np.arange(4)[:, None, None] * np.array([5.0, -2, 1])  # the whole body travels
    np.testing.assert_allclose(coverage(moved, [0, 3], root=0)[0], dist)


def test_beyond_a_million_frames_is_one_clear_line():
    from stream.selection.selectors import MAX_OPTIMAL_FRAMES

    assert MAX_OPTIMAL_FRAMES == 1_000_000
    with pytest.raises(ValueError, match="1000001 frames: the exact optimum takes clips of at most 1,000,000 frames"):
        optimal_path(np.zeros((MAX_OPTIMAL_FRAMES + 1, 1, 3)), 3)
