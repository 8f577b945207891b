"""The live processor's pose model: running standardisation, IncrementalPCA and MiniBatchKMeans.

The model learns from batches of raw feature rows (the frames since the
last refit) and labels any frame in between with plain numpy: project on
the current basis, take the nearest centre. A refit:

- the running mean and variance take the whole batch in (Chan et al.'s
  parallel update, :class:`RunningMoments`);
- incremental PCA on the batch, standardised (after the
  first fit, on every ``stride``-th row: neighbouring frames at 120 Hz are
  near duplicates); the dimension used is re-chosen to keep ``variance``
  of the variance; each component's sign is aligned with the previous basis;
- the K-means centres are carried into the new basis through feature space
  (so they stay where they were in pose space) and a mini-batch K-means step
  (no centre is re-seeded at random) moves them, so cluster ids stay stable.

Both learners are scikit-learn's ``IncrementalPCA`` and ``MiniBatchKMeans``
(``reassignment_ratio=0``) computed without their per-call overhead, to the bit
(:mod:`stream.live.learners`).

A refit produces a :class:`ModelState`, an immutable snapshot the processor labels with
(``project``, ``assign``), so the next refit can run elsewhere (a worker thread) while frames
are labelled with the current one. :class:`InlineFitter` and :class:`ThreadFitter` run the fits.

No clock, I/O or viewer here.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from stream.features.reduction import components_for, scale_of
from stream.live.learners import IncrementalPca, MiniBatchCentres

__all__ = [
    "Fitter",
    "InlineFitter",
    "ModelState",
    "OnlineModel",
    "RunningMoments",
    "ThreadFitter",
    "one_thread",
    "warm_up",
]

_CONTROLLER: list[Any] = []
_LOCK = threading.Lock()


class _Limit:
    """Who holds BLAS at one thread: warm_up for the rest of the process, or the threads learning now."""

    whole_process = False
    learning = 0  # threads inside one_thread
    limiter: Any = None  # what restores the limits from before the first of them


def warm_up() -> None:
    """Import scikit-learn and set up the thread controller now (about a second), so that the
    first refit of a live stream does not stall it; and run BLAS and OpenMP on one thread from
    now on, in this process. A live process's matrices are all small: on two cores, with a second
    BLAS thread the keyer's products ran end to end at 19,000 to 24,000 frames/s against 43,000
    on one (the refits are limited apart, :func:`one_thread`)."""
    with _LOCK:
        _controller().limit(limits=1)  # kept: never restored (set again if something has undone it)
        _Limit.whole_process = True


def _controller() -> Any:
    """The process's thread-pool controller, made once (under the lock): making one inspects every
    loaded library."""
    if not _CONTROLLER:
        # load the libraries first: a controller only knows the thread pools loaded before it
        import sklearn.cluster  # noqa: F401  (the K-means++ start)
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


@contextmanager
def one_thread() -> Iterator[None]:
    """BLAS and OpenMP on one thread while the model learns (a context manager): the matrices
    are small, and on two cores threads made refits four times slower (4,400 vs 18,000 frames/s).
    Threads that learn at once share the limit: the first in sets it, the last out restores what
    was there (a processor may fit in its caller's thread while the refit thread fits another
    stream's), unless :func:`warm_up` has set it for good."""
    with _LOCK:
        if _Limit.learning == 0:  # set even after warm_up: another library's limits may have undone it
            _Limit.limiter = _controller().limit(limits=1)
        _Limit.learning += 1
    try:
        yield
    finally:
        with _LOCK:
            _Limit.learning -= 1
            if _Limit.learning == 0 and _Limit.limiter is not None:
                if not _Limit.whole_process:
                    _Limit.limiter.restore_original_limits()
                _Limit.limiter = None


class RunningMoments:
    """Mean and variance of (n, D) batches of rows, updated batch by batch (Chan et al.)."""

    def __init__(self, n_features: int) -> None:
        self.count = 0
        self.mean = np.zeros(n_features)
        self.m2 = np.zeros(n_features)  # the sum of squared deviations from the mean

    def update(self, rows: NDArray) -> None:
        n_b = len(rows)
        mean_b = rows.mean(axis=0)
        m2_b = ((rows - mean_b) ** 2).sum(axis=0)
        n_a = self.count
        delta = mean_b - self.mean
        total = n_a + n_b
        self.mean = self.mean + delta * (n_b / total)
        self.m2 = self.m2 + m2_b + delta**2 * (n_a * n_b / total)
        self.count = total

    def std(self) -> NDArray:
        """The sample standard deviation (D,)."""
        return np.sqrt(self.m2 / max(self.count - 1, 1))


@dataclass(frozen=True, eq=False)
class ModelState:
    """What labelling needs of a fitted model: the standardisation ``(x - mean) / scale`` (D,),
    the PCA mean (D,) and the ``pca_dims`` components in use (pca_dims, D), the K-means
    ``centres`` (k, pca_dims), and how many ``refits`` made it."""

    mean: NDArray
    scale: NDArray
    pca_mean: NDArray
    components: NDArray
    centres: NDArray
    refits: int

    @property
    def pca_dims(self) -> int:
        return len(self.components)

    def project(self, x: NDArray) -> NDArray:
        """PCA coordinates (n, pca_dims) of raw features (n, D)."""
        return ((x - self.mean) / self.scale - self.pca_mean) @ self.components.T

    def assign(self, y: NDArray) -> NDArray:
        """The nearest centre of each projected frame (n,)."""
        return np.argmin(((y[:, None, :] - self.centres[None]) ** 2).sum(axis=2), axis=1)


class Fitter(Protocol):
    """Runs a model's refits: ``submit(fit)`` returns a future of its :class:`ModelState`."""

    def submit(self, fit: Callable[[], ModelState]) -> Future: ...


class InlineFitter:
    """Fits at once, in the caller's thread (offline: nothing to overlap)."""

    def submit(self, fit: Callable[[], ModelState]) -> Future:
        future: Future = Future()
        try:
            future.set_result(fit())
        except BaseException as e:  # handed to whoever takes the result
            future.set_exception(e)
        return future


class ThreadFitter:
    """Fits on one worker thread, in submission order (every stream's refits share it); the
    processor labels frames with the current model meanwhile. scikit-learn and numpy release
    the GIL in their compiled parts (the SVD, the distances), which is most of a fit."""

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kfm-refit")

    def submit(self, fit: Callable[[], ModelState]) -> Future:
        return self._pool.submit(fit)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class OnlineModel:
    """Standardise -> PCA -> K-means, learnt batch by batch from raw features (n, D).

    ``k`` clusters; at most ``n_components`` PCA components, of which the
    first ``pca_dims`` (keeping ``variance``) are used; ``seed`` for the
    K-means++ start; after the first fit the PCA and K-means see every
    ``stride``-th row of a batch.
    """

    def __init__(self, n_features: int, k: int, n_components: int, variance: float, seed: int, stride: int) -> None:
        self.k, self.variance, self.seed, self.stride = k, variance, seed, stride
        self.n_components = min(n_features, n_components)
        self.moments = RunningMoments(n_features)
        self.mean = np.zeros(n_features)  # the standardisation in use: (x - mean) / scale
        self.scale = np.ones(n_features)
        self.pca_mean = np.zeros(n_features)
        self.components = np.zeros((0, n_features))  # (n_components, D), sign-aligned with the previous fit
        self.pca_dims = 0
        self.centres = np.zeros((k, 0))  # (k, pca_dims)
        self.fitted = False
        self.refits = 0
        self._ipca: IncrementalPca | None = None
        self._kmeans: MiniBatchCentres | None = None

    def project(self, x: NDArray) -> NDArray:
        """PCA coordinates (n, pca_dims) of raw features (n, D)."""
        z = (x - self.mean) / self.scale
        return (z - self.pca_mean) @ self.components[: self.pca_dims].T

    def assign(self, y: NDArray) -> NDArray:
        """The nearest centre of each projected frame (n,)."""
        return np.argmin(((y[:, None, :] - self.centres[None]) ** 2).sum(axis=2), axis=1)

    def learn(self, rows: NDArray) -> ModelState:
        """One refit on a batch of raw features (n, D), finite (checked by the caller): the new
        state. Only the fitting thread touches this object; labelling uses the states it returns."""
        with one_thread():
            self._learn(rows)
        return self.state()

    def state(self) -> ModelState:
        """The current model as an immutable snapshot (copies)."""
        return ModelState(
            self.mean.copy(),
            self.scale.copy(),
            self.pca_mean.copy(),
            self.components[: self.pca_dims].copy(),
            self.centres.copy(),
            self.refits,
        )

    def _learn(self, rows: NDArray) -> None:
        old = (self.mean.copy(), self.scale.copy(), self.pca_mean.copy(), self.components[: self.pca_dims].copy())
        self.moments.update(rows)
        self.mean = self.moments.mean
        self.scale = scale_of(self.moments.std())
        if self.fitted:
            rows = rows[:: self.stride]  # the first fit takes every row
        z = (rows - self.mean) / self.scale
        if self._ipca is None:
            self._ipca = IncrementalPca(min(self.n_components, len(z)))
        self._ipca.partial_fit(z)  # z: float64, finite, its own (it is centred in place)
        assert self._ipca.components_ is not None
        comps = self._ipca.components_.copy()
        if len(self.components):
            signs = np.sign(np.einsum("ij,ij->i", comps, self.components))
            comps *= np.where(signs == 0, 1.0, signs)[:, None]
        self.components = comps
        self.pca_mean = self._ipca.mean_.copy()
        dims = components_for(self._ipca.explained_variance_ratio_, self.variance)
        init: Any = "k-means++"
        if self._kmeans is not None:
            # carry the centres through feature space into the new basis
            mean0, scale0, pmean0, comps0 = old
            x_centres = (self.centres @ comps0 + pmean0) * scale0 + mean0
            self.pca_dims = dims
            carried = self.project(x_centres)
            assert self._kmeans.cluster_centers_ is not None
            if carried.shape[1] == self._kmeans.cluster_centers_.shape[1]:
                self._kmeans.cluster_centers_ = carried
            else:  # the dimension changed: a new model that starts from the carried centres
                self._kmeans, init = None, carried
        self.pca_dims = dims
        if self._kmeans is None:
            self._kmeans = MiniBatchCentres(self.k, self.seed, init)
        self._kmeans.partial_fit(self.project(rows))
        assert self._kmeans.cluster_centers_ is not None
        self.centres = self._kmeans.cluster_centers_.copy()
        self.fitted = True
        self.refits += 1
