"""The two learners a refit runs, without scikit-learn's per-call overhead: incremental PCA (Ross et
al. 2008) and the mini-batch K-means step (Sculley 2010), as scikit-learn's ``IncrementalPCA`` and
``MiniBatchKMeans`` compute them, to the bit.

A refit of the live model is small (60 rows of 159 features, 8 centres in about 10 dimensions), so
scikit-learn's validation, array-namespace dispatch and thread-pool calls took 0.7 ms of its 1.7 ms
(measured: ``partial_fit`` of both, 19 refits of a 4,593-frame clip). Here the same numpy and LAPACK
calls run in the same order and nothing else:

- :class:`IncrementalPca` is ``IncrementalPCA.partial_fit`` for finite float64 rows: the running
  mean and variance (scikit-learn's ``_incremental_mean_and_var``), the stacked matrix of the old
  components, the centred batch and the mean correction, scipy's SVD (``gesdd``), the signs of
  ``svd_flip`` (each component's largest entry positive);
- :class:`MiniBatchCentres` is ``MiniBatchKMeans.partial_fit`` with ``reassignment_ratio=0`` and
  unit weights: k-means++ on the first batch (scikit-learn's public ``kmeans_plusplus``, the same
  random draws) or the centres given, then per batch the labels by BLAS ``dgemm`` called as
  scikit-learn's Cython calls it (``|c|^2 - 2 x.c``, first least) and each centre moved to the
  running mean of what it was given (``_minibatch_update_dense``: sums in sample order, then times
  the reciprocal count).

The tests fit both and scikit-learn's on the same batches (random ones, and a real clip's refits) and
compare every array bit for bit. No clock, I/O or viewer here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg
from scipy.linalg.blas import dgemm

__all__ = ["IncrementalPca", "MiniBatchCentres"]


class IncrementalPca:
    """``IncrementalPCA(n_components).partial_fit`` on finite float64 batches (n, D), n >= n_components
    on the first. After each: ``components_`` (n_components, D), ``singular_values_``,
    ``explained_variance_ratio_`` (n_components,), ``mean_`` and ``var_`` (D,) over every row seen."""

    def __init__(self, n_components: int) -> None:
        self.n_components = int(n_components)
        self.n_samples_seen_: Any = 0
        self.mean_: Any = 0.0
        self.var_: Any = 0.0
        self.components_: NDArray | None = None
        self.singular_values_ = np.zeros(0)
        self.explained_variance_ratio_ = np.zeros(0)

    def partial_fit(self, X: NDArray) -> None:
        """One batch (n, D), float64, C-ordered; it is centred in place."""
        n_samples, n_features = X.shape
        if self.components_ is None and not self.n_components <= min(n_samples, n_features):
            raise ValueError(f"n_components={self.n_components} needs at least as many rows and features")
        col_mean, col_var, n_total = _mean_and_var(X, self.mean_, self.var_, self.n_samples_seen_)
        if self.n_samples_seen_ == 0:
            X -= col_mean
        else:
            assert self.components_ is not None  # rows were seen
            col_batch_mean = np.mean(X, axis=0)
            X -= col_batch_mean
            mean_correction = np.sqrt((self.n_samples_seen_ / n_total) * n_samples) * (self.mean_ - col_batch_mean)
            X = np.vstack((self.singular_values_.reshape((-1, 1)) * self.components_, X, mean_correction))
        _, S, Vt = linalg.svd(X, full_matrices=False, check_finite=False)
        # svd_flip(u_based_decision=False): each row of Vt with its largest absolute entry positive
        signs = np.sign(Vt[np.arange(len(Vt)), np.argmax(np.abs(Vt), axis=1)])
        Vt *= signs[:, np.newaxis]
        ratio = S**2 / np.sum(col_var * n_total)
        k = self.n_components
        self.n_samples_seen_ = n_total
        self.components_, self.singular_values_, self.explained_variance_ratio_ = Vt[:k], S[:k], ratio[:k]
        self.mean_, self.var_ = col_mean, col_var


def _mean_and_var(X: NDArray, last_mean: Any, last_variance: Any, last_count: Any) -> tuple[NDArray, NDArray, Any]:
    """scikit-learn's ``_incremental_mean_and_var`` for finite rows without weights: the mean and
    variance (D,) of the rows seen before (``last_count`` of them) and ``X``, and the new count."""
    last_sample_count = np.asarray(np.repeat(last_count, X.shape[1]), dtype=np.float64)
    last_sum = last_mean * last_sample_count
    new_sum = np.sum(X, axis=0)
    new_sample_count = np.full(X.shape[1], float(X.shape[0]))  # n minus the NaN in each column: none
    updated_sample_count = last_sample_count + new_sample_count
    updated_mean = (last_sum + new_sum) / updated_sample_count
    T = new_sum / new_sample_count
    temp = X - T
    correction = np.sum(temp, axis=0)
    temp **= 2
    new_unnormalized_variance = np.sum(temp, axis=0)
    new_unnormalized_variance -= correction**2 / new_sample_count
    last_unnormalized_variance = last_variance * last_sample_count
    with np.errstate(divide="ignore", invalid="ignore"):
        last_over_new_count = last_sample_count / new_sample_count
        updated_unnormalized_variance = (
            last_unnormalized_variance
            + new_unnormalized_variance
            + last_over_new_count / updated_sample_count * (last_sum / last_over_new_count - new_sum) ** 2
        )
    zeros = last_sample_count == 0
    updated_unnormalized_variance[zeros] = new_unnormalized_variance[zeros]
    return updated_mean, updated_unnormalized_variance / updated_sample_count, updated_sample_count[0]


class MiniBatchCentres:
    """``MiniBatchKMeans(k, random_state=seed, init=init, reassignment_ratio=0).partial_fit`` on finite
    float64 batches (n, d), n >= k on the first; ``init``: "k-means++" or the first centres (k, d).
    ``cluster_centers_`` (k, d) after each batch; ``counts`` (k,) the rows each centre has taken."""

    def __init__(self, k: int, seed: int, init: str | NDArray = "k-means++") -> None:
        self.k, self.seed, self.init = int(k), int(seed), init
        self.cluster_centers_: NDArray | None = None
        self.counts = np.zeros(self.k)

    def partial_fit(self, X: NDArray) -> None:
        """One batch (n, d), float64."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        if self.cluster_centers_ is None:
            if isinstance(self.init, str):
                from sklearn.cluster import kmeans_plusplus

                centres, _ = kmeans_plusplus(X, self.k, random_state=self.seed)
            else:
                centres = np.array(self.init, dtype=np.float64, order="C")
                if centres.shape != (self.k, X.shape[1]):
                    raise ValueError(f"the first centres are {centres.shape}, not ({self.k}, {X.shape[1]})")
            self.cluster_centers_ = centres
            self.counts = np.zeros(self.k)
        centres = self.cluster_centers_
        labels = self._labels(X, centres)
        taken = np.bincount(labels, minlength=self.k)
        hit = taken > 0
        moved = centres[hit] * self.counts[hit, None]
        np.add.at(moved, np.cumsum(hit)[labels] - 1, X)  # in sample order, as the Cython loop adds
        self.counts[hit] += taken[hit]  # sums of unit weights: exact
        moved *= (1 / self.counts[hit])[:, None]
        centres[hit] = moved

    @staticmethod
    def _labels(X: NDArray, centres: NDArray) -> NDArray:
        """The nearest centre of each row, as ``lloyd_iter_chunked_dense`` finds it: ``|c|^2`` plus
        ``-2 x.c`` from ``dgemm`` with scikit-learn's operands and layout, the first least."""
        norms = np.einsum("ij,ij->i", centres, centres)  # row_norms(squared=True)
        distances = np.empty((len(X), len(centres)))
        distances[:] = norms
        # row-major C = -2 X C^T + C, in column-major terms C^T = -2 (centres^T)^T X^T + C^T
        out = dgemm(-2.0, centres.T, X.T, 1.0, distances.T, trans_a=True, overwrite_c=True)
        return np.argmin(out.T, axis=1)
