"""The refit's own learners against scikit-learn's, which they stand in for: IncrementalPca against
IncrementalPCA and MiniBatchCentres against MiniBatchKMeans, fitted on the same batches (random
ones of any shape and scale, and the live model's refits of a real clip), every array bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import sklearn
from conftest import DATA, HYPOTHESIS, require_shared
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import MiniBatchKMeans
from sklearn.decomposition import IncrementalPCA

from replay import load_motion
from replay.data import DEMO_CLIP
from stream.live import model as model_module
from stream.live.config import CandidateConfig, ProcessorConfig
from stream.live.learners import IncrementalPca, MiniBatchCentres
from stream.live.model import one_thread
from stream.live.processor import KeyframeProcessor


def same(a, b) -> bool:
    return np.asarray(a).shape == np.asarray(b).shape and np.array_equal(a, b)


def compare(batches: list[np.ndarray], n_components: int, k: int, seed: int, init="k-means++") -> None:
    """Both PCAs on the batches, then both K-means on each batch's projection (scikit-learn's)."""
    ours, theirs = IncrementalPca(n_components), IncrementalPCA(n_components=n_components)
    km_ours = MiniBatchCentres(k, seed, init)
    km_theirs = MiniBatchKMeans(
        n_clusters=k, random_state=seed, reassignment_ratio=0.0, n_init=1, init=init, batch_size=1024
    )
    with one_thread(), sklearn.config_context(assume_finite=True, skip_parameter_validation=True):
        for x in batches:
            ours.partial_fit(x.copy())
            theirs.partial_fit(x.copy(), check_input=False)
            assert same(ours.components_, theirs.components_)
            assert same(ours.singular_values_, theirs.singular_values_)
            assert same(ours.explained_variance_ratio_, theirs.explained_variance_ratio_)
            assert same(ours.mean_, theirs.mean_) and same(ours.var_, theirs.var_)
            assert ours.n_samples_seen_ == theirs.n_samples_seen_
            y = (x - theirs.mean_) @ theirs.components_[: init.shape[1] if not isinstance(init, str) else 3].T
            km_ours.partial_fit(y)
            km_theirs.partial_fit(y)
            assert same(km_ours.cluster_centers_, km_theirs.cluster_centers_)
            assert same(km_ours.counts, km_theirs._counts)


@settings(max_examples=60, **HYPOTHESIS)
@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.integers(8, 120), min_size=1, max_size=6),
    st.integers(3, 40),
    st.integers(2, 8),
    st.floats(1e-3, 1e3),
    st.booleans(),
)
def test_the_learners_are_scikit_learns_bit_for_bit(seed, sizes, n_features, k, scale, given_init):
    rng = np.random.default_rng(seed)
    n_components = min(sizes[0], n_features, 24)
    batches = [rng.normal(size=(n, n_features)) * scale + rng.normal(size=n_features) for n in sizes]
    init = rng.normal(size=(k, 3)) * scale if given_init else "k-means++"
    if min(n_components, 3) < 3 or sizes[0] < k:
        return
    compare(batches, n_components, k, seed % 1000, init)


@pytest.mark.parametrize("clip", [DEMO_CLIP, DATA / "bvh" / "cmu_13_29.bvh"], ids=["demo", "cmu_13_29"])
def test_the_live_models_refits_of_a_real_clip_are_scikit_learns(monkeypatch, clip):
    """The batches the live model fits on a clip (its LRI rows), standardised and strided as it fits them."""
    if not clip.exists():
        require_shared()
    m = load_motion(clip)
    rows: list[np.ndarray] = []
    learn = model_module.OnlineModel.learn
    monkeypatch.setattr(model_module.OnlineModel, "learn", lambda self, r: rows.append(r.copy()) or learn(self, r))
    KeyframeProcessor(m.skeleton, m.fps, "s", ProcessorConfig(candidates=CandidateConfig())).learn_many(m.positions)
    assert len(rows) >= 2
    z = [(r - r.mean(axis=0)) / (r.std(axis=0) + 1e-9) for r in rows]
    compare([z[0]] + [r[::4] for r in z[1:]], 24, 8, 0)


def test_too_few_rows_for_the_components_or_centres_is_refused():
    with pytest.raises(ValueError, match="n_components=5"):
        IncrementalPca(5).partial_fit(np.ones((4, 10)))
    with pytest.raises(ValueError, match="first centres"):
        MiniBatchCentres(3, 0, np.zeros((2, 2))).partial_fit(np.ones((5, 2)))
