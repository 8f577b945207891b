"""The thesis pipeline: the selection rule exactly as written, PCA to 95%, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DATA, needs_shared
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.decomposition import PCA as SkPCA

from replay import load_motion
from stream import components_for, cosine_turn, extract_keyframes, fit_pca, select_in_clusters, standardize


def thesis_rule(members: np.ndarray) -> tuple[int, float]:
    """Section 4.2 written as a loop, 1-based like the thesis: returns (sp - 1, sigma)."""

    def S(x, y):
        nx, ny = math.sqrt(sum(v * v for v in x)), math.sqrt(sum(v * v for v in y))
        if nx <= 1e-12 or ny <= 1e-12:
            return 1.0
        return sum(a * b for a, b in zip(x, y)) / (nx * ny)

    C = [None] + [list(row) for row in members]  # C[1] .. C[n]
    n = len(members)
    if n < 3:
        return n - 1, math.nan
    diff = lambda a, b: [p - q for p, q in zip(a, b)]  # noqa: E731
    sp, sigma = 2, S(diff(C[2], C[1]), diff(C[3], C[2]))
    for i in range(3, n):
        s = S(diff(C[i], C[i - 1]), diff(C[i + 1], C[i]))
        if s <= sigma:
            sp, sigma = i, s
    return sp - 1, sigma


@settings(max_examples=150, deadline=None)
@given(
    data=st.data(),
    n=st.integers(1, 40),
    k=st.integers(1, 5),
    d=st.integers(1, 4),
)
def test_selection_is_the_thesis_rule(data, n, k, d):
    # small integer coordinates make ties and repeated points common
    Y = np.array(
        data.draw(st.lists(st.lists(st.integers(-3, 3), min_size=d, max_size=d), min_size=n, max_size=n)), dtype=float
    )
    labels = np.array(data.draw(st.lists(st.integers(0, k - 1), min_size=n, max_size=n)))
    frames, scores = select_in_clusters(Y, labels, k)
    for c in range(k):
        members = np.flatnonzero(labels == c)
        if len(members) == 0:
            assert frames[c] == -1
            continue
        pos, sigma = thesis_rule(Y[members])
        assert frames[c] == members[pos]
        if math.isnan(sigma):
            assert math.isnan(scores[c])
        else:
            assert scores[c] == pytest.approx(sigma, abs=1e-12)


def test_cosine_turn_exact_values():
    pts = np.array([[0.0, 0], [1, 0], [2, 0], [2, 1], [1, 1]])
    np.testing.assert_allclose(cosine_turn(pts), [1.0, 0.0, 0.0])  # straight on, then two right angles
    assert cosine_turn(np.array([[0.0], [1.0], [0.0]]))[0] == -1.0  # a reversal
    assert cosine_turn(np.array([[0.0], [0.0], [1.0]]))[0] == 1.0  # a repeated point: undefined, counts as 1


def _cosine_turn_picked(points):
    """cosine_turn as it was: the defined pairs picked out first, then computed."""
    v = np.diff(np.asarray(points, dtype=np.float64), axis=0)
    a, b = v[:-1], v[1:]
    na, nb = np.sqrt((a * a).sum(axis=1)), np.sqrt((b * b).sum(axis=1))
    ok = (na > 1e-12) & (nb > 1e-12)
    out = np.ones(len(a))
    out[ok] = np.einsum("ij,ij->i", a[ok], b[ok]) / (na[ok] * nb[ok])
    return out


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 12).flatmap(
        lambda n: st.lists(
            st.lists(st.sampled_from([0.0, 1.0, -2.5]) | st.floats(-1e3, 1e3, width=32), min_size=n, max_size=n),
            min_size=0,
            max_size=9,
        ).map(lambda rows, n=n: np.array(rows, dtype=np.float64).reshape(len(rows), n))
    )
)
def test_cosine_turn_gives_the_bits_it_gave_picking_the_defined_pairs_first(points):
    # repeated rows make zero difference vectors (undefined: 1); dims 0 to 12, 0 to 9 points
    got, want = cosine_turn(points), _cosine_turn_picked(points)
    assert got.shape == want.shape and got.tobytes() == want.tobytes()
    assert cosine_turn(points[:3]).tobytes() == _cosine_turn_picked(points[:3]).tobytes()  # a live frame's three


def test_components_for_reaches_the_share():
    assert components_for(np.array([0.5, 0.3, 0.15, 0.05])) == 3
    assert components_for(np.array([0.5, 0.3, 0.14, 0.06])) == 4
    assert components_for(np.array([1.0, 0.0])) == 1


def test_standardize_guards_constant_dimensions():
    X = np.array([[1.0, 5.0, 0.0], [3.0, 5.0, 1e-20], [5.0, 5.0, 0.0]])
    Z, mean, scale = standardize(X)
    assert np.isfinite(Z).all()
    np.testing.assert_allclose(Z[:, 0], [-1.2247448713915890, 0, 1.2247448713915890])
    assert (Z[:, 1] == 0).all() and scale[1] == 1.0 and scale[2] == 1.0


@needs_shared
def test_pca_matches_scikit_learn():
    m = load_motion(DATA / "asfamc" / "hdm05" / "HDM_dg_06-03_03_120.amc")
    from stream import LRI

    Z, _, _ = standardize(LRI(m.skeleton)(m.positions))
    ours = fit_pca(Z, 0.95)
    ref = SkPCA(svd_solver="full").fit(Z)
    np.testing.assert_allclose(ours.explained_ratio[:20], ref.explained_variance_ratio_[:20], atol=1e-10)
    cumulative = np.cumsum(ref.explained_variance_ratio_)
    assert ours.n_components == int(np.argmax(cumulative >= 0.95)) + 1
    for mine, theirs in zip(ours.components, ref.components_[: ours.n_components]):
        assert abs(abs(mine @ theirs) - 1) < 1e-8  # the same axes, up to sign
    assert 2 <= ours.n_components <= 30


@needs_shared
@pytest.mark.parametrize("features", ["lri", "cartesian"])
def test_extract_keyframes_on_a_real_trial(features):
    m = load_motion(DATA / "bvh" / "bandai_1_kick_normal_001.bvh")
    r = extract_keyframes(m, k=5, features=features, seed=3)
    assert len(r.indices) == 5 and list(r.indices) == sorted(set(r.indices))
    assert sorted(r.clusters) == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(r.labels[r.indices], r.clusters)  # each keyframe lies in its cluster
    np.testing.assert_array_equal(r.cluster_sizes, np.bincount(r.labels)[r.clusters])
    assert r.cluster_sizes.sum() == m.n_frames and r.labels[0] == 0  # ids by first appearance
    np.testing.assert_allclose(r.times, r.indices / 30.0)
    assert 1 <= r.pca_dims < 60
    again = extract_keyframes(m, k=5, features=features, seed=3)
    np.testing.assert_array_equal(again.indices, r.indices)
    np.testing.assert_array_equal(again.labels, r.labels)


@needs_shared
def test_extract_keyframes_rejects_impossible_k():
    m = load_motion(DATA / "bvh" / "bandai_1_bow_normal_001.bvh")
    with pytest.raises(ValueError, match="between 1 and the number of frames"):
        extract_keyframes(m, k=m.n_frames + 1)
    still = m.frames(np.zeros(10, dtype=int))  # ten copies of one pose
    with pytest.raises(ValueError, match="only 1 distinct poses"):
        extract_keyframes(still, k=2)
