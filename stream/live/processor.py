"""The live keyframe processor: the thesis pipeline, one frame at a time, causally.

Per frame (numpy on cached arrays, no scikit-learn call): LRI features (the
same :class:`~stream.features.lri.LRI` as offline), standardisation with running
statistics, projection on the current PCA basis, the nearest K-means centre,
and the thesis' cosine score on consecutive difference vectors,
``S(y_t - y_(t-1), y_(t+1) - y_t)``, known once frame ``t + 1`` is in.

Which frames become keyframe events is the ``selector``'s choice:

- ``"error"`` (the default): the :class:`~stream.live.keyer.Keyer` on the joint
  positions, the keys of least linear-reconstruction error for their number,
  each key costing ``key_error`` (a fraction of body height): a key must
  save the squared error of one second of every joint off by that much.
  Measured on the shared data (``make eval``), its error is within a few per
  cent of the exact optimum with as many keys.
- ``"thesis"``: the thesis' rule made causal: the
  :class:`~stream.live.segments.Segmenter` cuts the stream into runs of one
  cluster, and each run's frame with the lowest cosine score is its key.

Either way an event carries the key frame's cluster and score.

Every ``refit_every`` frames (after a warm-up of ``warmup`` frames, all of
which are then labelled too), the model learns from the frames since the
last refit:

- the running mean and variance take them in (Chan's parallel update);
- ``IncrementalPCA.partial_fit`` on them, standardised; the dimension used is
  re-chosen to keep ``variance`` of the variance; each component's sign is
  aligned with the previous basis;
- the K-means centres are carried into the new basis (through feature space,
  so they stay where they were in pose space) and
  ``MiniBatchKMeans.partial_fit`` (``reassignment_ratio=0``: no centre is
  re-seeded at random) moves them, so cluster ids stay stable.

Refits happen at fixed frame counts and every per-frame step is elementwise,
so the events do not depend on how frames are batched: feeding a file in one
call or frame by frame over a socket gives the same events. Positions are
rounded to float32 on the way in, as they are on the wire.

Memory is bounded: the frames since the last refit, a ring of the last
``ring`` frames (for the poses of pending keyframes), the model, the keyer's
frames since its last committed key (at most ``max_span`` and
``max_latency`` worth).

Events are :class:`~stream.live.events.KeyframeEvent` values; ``to_json()`` is the
wire protocol's object.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton, body_height
from stream.features.lri import LRI
from stream.features.reduction import components_for
from stream.live.events import KeyframeEvent
from stream.live.keyer import Keyer
from stream.live.segments import Closed, Segmenter
from stream.selection.cosine import cosine_turn

__all__ = ["MAX_PROCESSOR_BYTES", "KeyframeProcessor", "ProcessorConfig", "SELECTORS", "warm_up"]

SELECTORS = ("error", "thesis")
#: Largest buffers one processor may allocate (31 joints at 120 Hz take about 1 MiB).
MAX_PROCESSOR_BYTES = 256 << 20


_CONTROLLER = []


def warm_up() -> None:
    """Import scikit-learn and set up the thread controller now (about a second), so
    that the first refit of a live stream does not stall it."""
    _one_thread()


def _one_thread():
    """BLAS and OpenMP on one thread while the model learns: the matrices are small,
    and on two cores threads made refits four times slower (4,400 vs 18,000 frames/s)."""
    if not _CONTROLLER:
        # load the libraries first: a controller only knows the thread pools loaded before it
        import sklearn.cluster  # noqa: F401
        import sklearn.decomposition  # noqa: F401
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1)


@dataclass(frozen=True)
class ProcessorConfig:
    """Hyperparameters. Times are in seconds of stream time and become frame
    counts at the stream's own rate.

    ``k`` clusters; ``refit`` seconds between model updates (the B of the
    design: 240 frames at 120 Hz); ``warmup`` seconds before the first fit
    (at least ``k`` frames); ``max_components`` the IncrementalPCA size (the
    dimension used is at most this); ``persist`` frames a label change must
    hold; ``max_latency`` seconds from a keyframe to its event; ``seed`` for
    MiniBatchKMeans. ``fit_rate``: the partial fits see at most this many frames
    per second of stream (every fourth frame at 120 Hz, all at 30 Hz):
    neighbouring frames at 120 Hz are near duplicates, and the fits are the
    processor's main cost (an SVD of 145 x 159 takes 2.7 ms here); the
    running statistics still take every frame.

    ``selector``: ``"error"`` or ``"thesis"`` (see the module). For ``"error"``,
    ``key_error`` is the fraction of body height that prices a key and
    ``max_span`` the longest interval between two keys, in seconds;
    ``key_rate`` how many frames per second the keyer sees, as candidate keys
    and as samples of the error (every fourth frame at 120 Hz, all at 30 Hz and
    below; its work falls with the square of that stride). Keys are emitted at
    most ``max_latency`` after they happen.
    ``persist`` is the thesis selector's.
    """

    k: int = 8
    refit: float = 2.0
    fit_rate: float = 30.0
    warmup: float = 0.5
    max_components: int = 24
    variance: float = 0.95
    persist: int = 3
    max_latency: float = 1.0
    seed: int = 0
    selector: str = "error"
    key_error: float = 0.01
    max_span: float = 2.0
    key_rate: float = 30.0

    def __post_init__(self) -> None:
        if self.selector not in SELECTORS:
            raise ValueError(f"unknown selector {self.selector!r}; expected one of {', '.join(SELECTORS)}")
        if not (self.key_error > 0 and self.key_rate > 0 and self.max_span > self.max_latency):
            raise ValueError("key_error and key_rate must be positive and max_span longer than max_latency")
        if self.k < 1 or self.persist < 1 or self.max_components < 1:
            raise ValueError("k, persist and max_components must be positive")
        if not (self.refit > 0 and self.warmup > 0 and self.max_latency > 0 and self.fit_rate > 0):
            raise ValueError("refit, warmup, max_latency and fit_rate must be positive")
        if not 0 < self.variance <= 1:
            raise ValueError("variance must be in (0, 1]")

    def frames(self, fps: float) -> tuple[int, int, int]:
        """(refit_every, warmup, max_latency) in frames at ``fps``."""
        refit_every = max(int(round(self.refit * fps)), 1)
        warmup = max(int(round(self.warmup * fps)), self.k, 2)
        latency = max(int(round(self.max_latency * fps)), self.persist + 1)
        return refit_every, warmup, latency


class KeyframeProcessor:
    """One stream's live keyframe picker. ``learn_many`` / ``learn_one`` feed
    it frames in sequence order and return the events they complete;
    ``flush`` ends the stream."""

    def __init__(
        self,
        skeleton: Skeleton,
        fps: float,
        stream: str = "",
        config: ProcessorConfig | None = None,
        instance: int = 0,
        max_bytes: int = MAX_PROCESSOR_BYTES,
    ) -> None:
        self.config = config or ProcessorConfig()
        self.skeleton = skeleton
        self.fps = float(fps)
        self.stream = stream
        self.instance = instance
        self.lri = LRI(skeleton)
        c = self.config
        d = self.lri.n_features
        self.refit_every, self.warmup, latency_frames = c.frames(self.fps)
        self._stride = max(int(round(self.fps / c.fit_rate)), 1)
        self._n_components = min(d, c.max_components, self.warmup)
        self.segmenter = Segmenter(c.persist, latency_frames)
        self._joints = np.flatnonzero(~skeleton.end_site)  # the keyer's joints, as evaluated
        self._latency_frames = latency_frames
        ring_size = latency_frames + c.persist + self.refit_every + self.warmup + 8
        # the two buffers that grow with rate and joints: the rows since the last refit, the ring of frames
        self.memory_bytes = 8 * d * max(self.warmup, self.refit_every) + 12 * skeleton.n_joints * ring_size
        if d == 0:
            raise ValueError(f"its {skeleton.n_joints} joints give no LRI features (too few joints)")
        if self.memory_bytes > max_bytes:
            raise ValueError(
                f"{skeleton.n_joints} joints at {self.fps:g} Hz need {self.memory_bytes / 2**20:.0f} MiB "
                f"of buffers, over the limit of {max_bytes / 2**20:.0f} MiB"
            )
        self.keyer: Keyer | None = None  # made at the first frame, which gives the body height
        self._last_key = -1
        # frames since the last refit (raw features), bounded by max(warmup, refit_every)
        self._fit_rows = np.empty((max(self.warmup, self.refit_every), d))
        self._fit_n = 0
        self._fitted = False
        # frames waiting for the first model: (features, seq) chunks
        self._backlog: list[tuple[NDArray, NDArray]] = []
        # running statistics of the raw features
        self._count = 0
        self._mean = np.zeros(d)
        self._m2 = np.zeros(d)
        self._scale = np.ones(d)
        # the model, as plain arrays
        self._ipca = None
        self._kmeans = None
        self._pca_mean = np.zeros(d)
        self._components = np.zeros((0, d))  # (n_components, D), sign-aligned
        self.pca_dims = 0
        self.centres = np.zeros((c.k, 0))  # (k, pca_dims)
        # the last two frames' raw features, for the cosine score across chunks
        self._tail_x = np.zeros((0, d))
        self._tail_seq = np.zeros(0, dtype=np.int64)
        self._tail_label = np.zeros(0, dtype=np.intp)
        # a ring of recent frames for the poses of keyframes still to be emitted
        self._ring_size = ring_size
        self._ring_pos = np.zeros((self._ring_size, skeleton.n_joints, 3), dtype=np.float32)
        self._ring_arrival = np.zeros(self._ring_size)
        self._ring_seq = np.full(self._ring_size, -1, dtype=np.int64)
        self._ring_label = np.zeros(self._ring_size, dtype=np.intp)
        self._ring_score = np.full(self._ring_size, np.nan)
        self.last_seq = -1
        self.frames = 0
        self.events = 0
        self.refits = 0
        # an optional observer (a viewer), duck-typed:
        # frames(seq, positions, y, labels, pca_dims), scores(seq, scores), refit(seq, centres)
        self.observer: Any = None

    # -- public API -----------------------------------------------------------------------

    def learn_one(
        self, positions: NDArray, seq: int | None = None, arrival: float | None = None
    ) -> list[KeyframeEvent]:
        """One frame (J, 3); ``seq`` defaults to the next one."""
        return self.learn_many(
            np.asarray(positions)[None], None if seq is None else [seq], None if arrival is None else [arrival]
        )

    def learn_many(self, positions: NDArray, seq=None, arrival=None) -> list[KeyframeEvent]:
        """Frames (n, J, 3) in increasing ``seq`` order (default: consecutive after the
        last); ``arrival`` (n,) perf_counter seconds, default now. Returns events."""
        positions = np.asarray(positions, dtype=np.float32)
        n = len(positions)
        if n == 0:
            return []
        if not np.isfinite(positions.sum(dtype=np.float64)):  # one reduction: nan and inf propagate
            raise ValueError("positions contain nan or inf")
        seq = np.arange(self.last_seq + 1, self.last_seq + 1 + n) if seq is None else np.asarray(seq, dtype=np.int64)
        if seq[0] <= self.last_seq or np.any(np.diff(seq) <= 0):
            raise ValueError("frames must come in increasing seq order")
        arrival = np.full(n, _time.perf_counter()) if arrival is None else np.asarray(arrival, dtype=np.float64)
        if self.keyer is None and self.config.selector == "error":
            self._make_keyer(positions[0])
        self.last_seq = int(seq[-1])
        self.frames += n
        events: list[KeyframeEvent] = []
        i = 0
        while i < n:  # split at refit boundaries, which fall at fixed frame counts
            target = self.refit_every if self._fitted else self.warmup
            j = min(n, i + target - self._fit_n)
            slot = seq[i:j] % self._ring_size  # chunks are short enough that the ring keeps pending keyframes
            self._ring_pos[slot] = positions[i:j]
            self._ring_arrival[slot] = arrival[i:j]
            self._ring_seq[slot] = seq[i:j]
            x = self.lri(positions[i:j].astype(np.float64))  # chunk by chunk: small arrays stay in cache
            self._fit_rows[self._fit_n : self._fit_n + (j - i)] = x
            self._fit_n += j - i
            if self._fitted:
                events += self._label(x, seq[i:j])
            else:
                self._backlog.append((x, seq[i:j]))
            if self._fit_n == target:
                self._refit()
                events += self._label_backlog()
            i = j
        return events

    def _make_keyer(self, first: NDArray) -> None:
        c = self.config
        height = body_height(self.skeleton, first[None].astype(np.float64), self.skeleton.offsets[None])
        # the keyer sees every stride-th frame (its candidates and the samples of its error, which
        # at 120 Hz is the same as every frame's to a few per cent), so a key is priced for those
        self._key_stride = stride = max(int(round(self.fps / c.key_rate)), 1)
        key_cost = len(self._joints) * (c.key_error * height) ** 2 * self.fps / stride
        # the recursion runs five times a second: its fixed cost per run (about 0.2 ms of numpy calls)
        # shared by a fifth of a second of frames
        group = max(int(round(self.fps / 5.0)), 1)
        # committed at a candidate (up to stride - 1 late), emitted with the next group (up to group later)
        commit = max(self._latency_frames - stride - group, 1)
        span = max(int(round(c.max_span * self.fps)), commit + 1)
        self.keyer = Keyer(3 * len(self._joints), key_cost, commit, span, 1, group)

    def _keyer_push(self, seq: NDArray, last: bool = False) -> list:
        """Frames whose score is known go to the keyer (every stride-th, and the last of the
        stream); its keys become segments."""
        if not last:
            seq = seq[seq % self._key_stride == 0]
        if not len(seq):
            return []
        x = self._ring_pos[seq % self._ring_size][:, self._joints].reshape(len(seq), -1)
        return self._keys(self.keyer.push(x, seq))

    def _keys(self, keys: list[tuple[int, int]]) -> list[Closed]:
        out = []
        for key, decided in keys:
            slot = key % self._ring_size
            out.append(
                Closed(
                    key, float(self._ring_score[slot]), int(self._ring_label[slot]), self._last_key + 1, key, decided
                )
            )
            self._last_key = key
        return out

    def _label_backlog(self) -> list[KeyframeEvent]:
        if not self._backlog:
            return []
        backlog, self._backlog = self._backlog, []
        return self._label(np.concatenate([b[0] for b in backlog]), np.concatenate([b[1] for b in backlog]))

    def flush(self) -> list[KeyframeEvent]:
        """End of stream: label what waits, close the open segment."""
        events: list[KeyframeEvent] = []
        if not self._fitted and self._fit_n >= max(self.config.k, 2):
            self._refit()  # a stream shorter than the warm-up: fit on what there is
            events += self._label_backlog()
        if self._fitted and len(self._tail_seq):
            # the last frame has no successor: it joins with an unknown score
            last = self._tail_seq[-1:]
            slot = last % self._ring_size
            self._ring_label[slot], self._ring_score[slot] = self._tail_label[-1], np.nan
            if self.config.selector == "thesis":
                events += self._events(self.segmenter.push(last, self._tail_label[-1:], np.array([np.nan])))
            else:
                events += self._events(self._keyer_push(last, last=True))
            self._tail_seq = self._tail_seq[:0]
        if self.config.selector == "thesis":
            events += self._events(self.segmenter.flush(self.last_seq))
        elif self.keyer is not None:
            events += self._events(self._keys(self.keyer.flush()))
        return events

    # -- the model ------------------------------------------------------------------------------

    def _project(self, x: NDArray) -> NDArray:
        z = (x - self._mean) / self._scale
        return (z - self._pca_mean) @ self._components[: self.pca_dims].T

    def _refit(self) -> None:
        import sklearn

        # the rows are finite (checked on the way in) and the parameters fixed: skip
        # scikit-learn's per-call validation
        with _one_thread(), sklearn.config_context(assume_finite=True, skip_parameter_validation=True):
            self._refit_model()
        if self.observer is not None:
            self.observer.refit(self.last_seq, self.centres)

    def _refit_model(self) -> None:
        from sklearn.cluster import MiniBatchKMeans
        from sklearn.decomposition import IncrementalPCA

        c = self.config
        rows = self._fit_rows[: self._fit_n]
        self._fit_n = 0
        old = (self._mean.copy(), self._scale.copy(), self._pca_mean.copy(), self._components[: self.pca_dims].copy())
        # Chan et al.'s parallel update of the running mean and variance
        n_b = len(rows)
        mean_b = rows.mean(axis=0)
        m2_b = ((rows - mean_b) ** 2).sum(axis=0)
        n_a = self._count
        delta = mean_b - self._mean
        total = n_a + n_b
        self._mean = self._mean + delta * (n_b / total)
        self._m2 = self._m2 + m2_b + delta**2 * (n_a * n_b / total)
        self._count = total
        std = np.sqrt(self._m2 / max(total - 1, 1))
        self._scale = np.where(std > 1e-9 * max(float(std.max()), 1e-300), std, 1.0)
        if self._fitted:
            rows = rows[:: self._stride]  # the first fit takes every warm-up frame
        z = (rows - self._mean) / self._scale
        if self._ipca is None:
            self._ipca = IncrementalPCA(n_components=min(self._n_components, len(z)))
        self._ipca.partial_fit(z)
        comps = self._ipca.components_.copy()
        if len(self._components):
            signs = np.sign(np.einsum("ij,ij->i", comps, self._components))
            comps *= np.where(signs == 0, 1.0, signs)[:, None]
        self._components = comps
        self._pca_mean = self._ipca.mean_.copy()
        new_dims = components_for(self._ipca.explained_variance_ratio_, c.variance)
        y = None
        if self._kmeans is None:
            self.pca_dims = new_dims
            y = self._project(rows)
            self._kmeans = MiniBatchKMeans(
                n_clusters=c.k,
                random_state=c.seed,
                reassignment_ratio=0.0,
                n_init=1,
                batch_size=max(self.refit_every, self.warmup),
            )
        else:
            # carry the centres through feature space into the new basis
            mean0, scale0, pmean0, comps0 = old
            x_centres = (self.centres @ comps0 + pmean0) * scale0 + mean0
            self.pca_dims = new_dims
            carried = self._project(x_centres)
            if carried.shape[1] == self._kmeans.cluster_centers_.shape[1]:
                self._kmeans.cluster_centers_ = carried
            else:  # the dimension changed: a new model that starts from the carried centres
                self._kmeans = MiniBatchKMeans(
                    n_clusters=c.k,
                    random_state=c.seed,
                    reassignment_ratio=0.0,
                    n_init=1,
                    init=carried,
                    batch_size=max(self.refit_every, self.warmup),
                )
            y = self._project(rows)
        self._kmeans.partial_fit(y)
        self.centres = self._kmeans.cluster_centers_.copy()
        self._fitted = True
        self.refits += 1

    # -- per frame ------------------------------------------------------------------------------

    def _label(self, x: NDArray, seq: NDArray) -> list[KeyframeEvent]:
        """Project, label and score frames; push those whose score is known."""
        t = len(self._tail_seq)
        xs = np.concatenate([self._tail_x, x])
        seqs = np.concatenate([self._tail_seq, seq])
        y = self._project(xs)
        labels = np.argmin(((y[:, None, :] - self.centres[None]) ** 2).sum(axis=2), axis=1)
        labels[:t] = self._tail_label  # a frame keeps the label it got when it came
        scores = np.full(len(y), np.nan)
        if len(y) >= 3:
            scores[1:-1] = cosine_turn(y)  # the thesis' S on consecutive difference vectors
        # the tail holds up to two earlier frames: the newer one still waits for its score, the
        # older (if two) was pushed already and only gives the difference vector
        ready = slice(1 if t == 2 else 0, len(y) - 1)
        slot = seqs[ready] % self._ring_size
        self._ring_label[slot], self._ring_score[slot] = labels[ready], scores[ready]
        if self.config.selector == "thesis":
            closed = self.segmenter.push(seqs[ready], labels[ready], scores[ready])
        else:
            closed = self._keyer_push(seqs[ready])
        if self.observer is not None:
            self.observer.frames(seq, self._ring_pos[seq % self._ring_size], y[t:], labels[t:], self.pca_dims)
            self.observer.scores(seqs[ready], scores[ready])
        self._tail_x, self._tail_seq, self._tail_label = xs[-2:], seqs[-2:], labels[-2:]
        return self._events(closed)

    def _events(self, closed) -> list[KeyframeEvent]:
        now = _time.perf_counter()
        events = []
        for c in closed:
            slot = c.seq % self._ring_size
            assert self._ring_seq[slot] == c.seq, "keyframe left the ring before it was emitted"
            events.append(
                KeyframeEvent(
                    stream=self.stream,
                    instance=self.instance,
                    seq=int(c.seq),
                    time=c.seq / self.fps,
                    cluster=int(c.cluster),
                    score=None if math.isnan(c.score) else round(float(c.score), 6),
                    segment_start=int(c.start),
                    segment_end=int(c.end),
                    latency_frames=int(c.decided + 1 - c.seq),
                    latency_ms=round((now - self._ring_arrival[slot]) * 1000.0, 3),
                    pose=tuple(map(tuple, self._ring_pos[slot].astype(float).round(4).tolist())),
                )
            )
        self.events += len(events)
        return events
