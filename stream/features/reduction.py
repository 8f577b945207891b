"""Standardisation and PCA to the dimension that keeps a share of the variance.

Shapes: ``X`` (T, D) features -> ``Z`` (T, D) standardised -> ``Y`` (T, n) PCA
coordinates, n the smallest number of components whose explained variance
reaches ``variance`` (0.95 in the thesis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CONSTANT", "PCA", "components_for", "fit_pca", "scale_of", "standardize"]

#: A dimension whose standard deviation is below this share of the largest one
#: is constant (up to rounding) and is centred but not scaled.
CONSTANT = 1e-9


def scale_of(std: NDArray) -> NDArray:
    """The divisor of each dimension (D,): its standard deviation, or 1 where it is constant."""
    return np.where(std > CONSTANT * max(float(std.max(initial=0.0)), 1e-300), std, 1.0)


def standardize(X: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Z-scores per dimension: ``(X - mean) / scale``, and ``mean`` and ``scale`` (D,).

    A constant dimension (see :data:`CONSTANT`) gets scale 1, so it stays
    at zero instead of becoming 0/0 or amplified rounding noise.
    """
    X = np.asarray(X, dtype=np.float64)
    mean = X.mean(axis=0)
    std = X.std(axis=0)
    scale = scale_of(std)
    return (X - mean) / scale, mean, scale


def components_for(explained_ratio: NDArray, variance: float = 0.95) -> int:
    """The smallest n with ``sum(explained_ratio[:n]) >= variance`` (at least 1)."""
    cumulative = np.cumsum(explained_ratio)
    return int(min(np.searchsorted(cumulative, variance - 1e-12) + 1, max(len(cumulative), 1)))


@dataclass(frozen=True)
class PCA:
    """A fitted PCA: ``Y = (Z - mean) @ components.T``.

    ``components`` (n, D) are orthonormal rows, each signed so that its
    largest-magnitude entry is positive (deterministic, as scikit-learn's
    ``svd_flip``); ``explained_ratio`` (D,) is for all components.
    """

    mean: NDArray
    components: NDArray
    explained_ratio: NDArray

    @property
    def n_components(self) -> int:
        return self.components.shape[0]

    def transform(self, Z: NDArray) -> NDArray:
        return (np.asarray(Z) - self.mean) @ self.components.T


def fit_pca(Z: NDArray, variance: float = 0.95) -> PCA:
    """PCA of ``Z`` (T, D) keeping the fewest components that explain ``variance``.

    Eigen-decomposition of the D x D covariance: for T >> D (thousands of
    frames, a few hundred features) it is several times faster than an SVD
    of the data and as accurate as the thesis needs. With fewer frames than
    features (a short clip of a large rig) it decomposes the T x T Gram
    matrix instead, so time and memory follow the smaller side.
    """
    Z = np.asarray(Z, dtype=np.float64)
    mean = Z.mean(axis=0)
    C = Z - mean
    t, d = C.shape
    if t < d:
        values, u = np.linalg.eigh(C @ C.T / max(t - 1, 1))
        values, u = np.clip(values[::-1], 0.0, None), u[:, ::-1]
        keep = values > values[0] * 1e-12 if values[0] > 0 else np.zeros(t, dtype=bool)
        vectors = np.zeros((t, d))
        vectors[keep] = (C.T @ u[:, keep]).T / np.sqrt(values[keep] * max(t - 1, 1))[:, None]
        values = np.r_[np.where(keep, values, 0.0), np.zeros(d - t)]
    else:
        cov = C.T @ C / max(t - 1, 1)
        values, vectors = np.linalg.eigh(cov)
        values = np.clip(values[::-1], 0.0, None)
        vectors = vectors[:, ::-1].T
    total = values.sum()
    ratio = values / total if total > 0 else np.r_[1.0, np.zeros(len(values) - 1)]
    n = components_for(ratio, variance)
    comps = vectors[:n]
    signs = np.sign(comps[np.arange(n), np.argmax(np.abs(comps), axis=1)])
    comps = comps * np.where(signs == 0, 1.0, signs)[:, None]
    return PCA(mean, comps, ratio)
