"""The thesis' offline keyframe pipeline (section 4), on a whole motion.

features (LRI or Cartesian) -> standardise -> PCA keeping 95% of the
variance -> K-means with k clusters -> in each cluster, the member where the
motion turns most (:mod:`stream.selection.cosine`). One keyframe per cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Motion
from stream.features.cartesian import Cartesian
from stream.features.lri import LRI
from stream.features.reduction import fit_pca, standardize
from stream.selection.cosine import select_in_clusters

__all__ = ["FEATURES", "Keyframes", "extract_keyframes", "pose_features"]

FEATURES = ("lri", "cartesian")


@dataclass(frozen=True)
class Keyframes:
    """Keyframes of one motion, sorted by frame.

    ``indices`` (k,) 0-based frames in file order; ``times`` (k,) seconds;
    ``clusters`` (k,) the cluster of each keyframe; ``cluster_sizes`` (k,)
    its member count; ``scores`` (k,) its cosine similarity (NaN where the
    cluster has fewer than 3 members); ``labels`` (T,) the cluster of every
    frame; ``pca_dims`` the PCA dimension used. Cluster ids are numbered in
    order of first appearance in time, so cluster 0 holds frame 0; ``seed`` the K-means seed used.
    """

    indices: NDArray[np.intp]
    times: NDArray[np.float64]
    clusters: NDArray[np.intp]
    cluster_sizes: NDArray[np.intp]
    scores: NDArray[np.float64]
    labels: NDArray[np.intp]
    pca_dims: int
    features: str
    k: int
    seed: int = 0

    def to_json(self, file: str, motion: Motion) -> dict[str, Any]:
        """The document ``kfm extract --json`` writes, for these keyframes of ``motion`` read from ``file``."""
        return {
            "file": file,
            "frames": motion.n_frames,
            "fps": motion.fps,
            "features": self.features,
            "k": self.k,
            "seed": self.seed,
            "pca_dims": self.pca_dims,
            "unit": motion.unit,
            "keyframes": [
                {
                    "seq": int(i),
                    "time": round(float(t), 6),
                    "cluster": int(c),
                    "cluster_size": int(n),
                    "score": None if math.isnan(sc) else round(float(sc), 6),
                }
                for i, t, c, n, sc in zip(self.indices, self.times, self.clusters, self.cluster_sizes, self.scores)
            ],
        }


def pose_features(motion: Motion, features: str = "lri") -> NDArray:
    """Per-frame features (T, D): ``"lri"`` or ``"cartesian"``."""
    if features == "lri":
        return LRI(motion.skeleton)(motion.positions)
    if features == "cartesian":
        return Cartesian(motion.skeleton)(motion.positions)
    raise ValueError(f"unknown features {features!r}; expected one of {', '.join(FEATURES)}")


def extract_keyframes(
    motion: Motion, k: int = 5, features: str = "lri", seed: int = 0, variance: float = 0.95, n_init: int = 4
) -> Keyframes:
    """The thesis pipeline on ``motion``: ``k`` keyframes, deterministic for a ``seed``.

    K-means is scikit-learn's (k-means++ seeding, Lloyd iterations), run
    ``n_init`` times from seeds drawn from ``seed``, keeping the lowest
    inertia; the thesis used MATLAB's ``kmeans`` and does not say how often.
    """
    X = pose_features(motion, features)
    n = X.shape[0]
    if X.shape[1] == 0:
        raise ValueError(f"its {motion.skeleton.n_joints} joints give no {features} features (too few joints)")
    if not 1 <= k <= n:
        raise ValueError(f"k must be between 1 and the number of frames ({n}), not {k}")
    Z, _, _ = standardize(X)
    pca = fit_pca(Z, variance)
    Y = pca.transform(Z)
    distinct = len(np.unique(np.round(Y, 12), axis=0))
    if distinct < k:
        raise ValueError(f"the motion has only {distinct} distinct poses, fewer than k={k}")
    from sklearn.cluster import KMeans  # imported here: it takes a second, and `kfm info` needs none of it

    km = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit(Y)
    # number clusters by first appearance in time
    _, first = np.unique(km.labels_, return_index=True)
    rank = np.empty(k, dtype=np.intp)
    rank[np.argsort(first)] = np.arange(k)
    labels = rank[km.labels_]
    frames, scores = select_in_clusters(Y, labels, k)
    sizes = np.bincount(labels, minlength=k)
    order = np.argsort(frames)
    idx = frames[order]
    return Keyframes(
        indices=idx,
        times=idx / motion.fps,
        clusters=order.astype(np.intp),
        cluster_sizes=sizes[order],
        scores=scores[order],
        labels=labels,
        pca_dims=pca.n_components,
        features=features,
        k=k,
        seed=seed,
    )
