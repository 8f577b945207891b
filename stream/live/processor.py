"""The live keyframe processor: the thesis pipeline, one frame at a time, causally.

Per frame (numpy on cached arrays, no scikit-learn call): LRI features (the
same :class:`~stream.features.lri.LRI` as offline), standardisation with running
statistics, projection on the current PCA basis, the nearest K-means centre,
and the thesis' cosine score on consecutive difference vectors,
``S(y_t - y_(t-1), y_(t+1) - y_t)``, known once frame ``t + 1`` is in.

Which frames become keyframe events is the choice of a
:class:`~stream.live.selector.LiveSelector` named by ``config.selector``, its parameters:
``"error"`` (:class:`~stream.live.selector.ErrorParams`, the default: least reconstruction
error for the keys' number, handed each frame as it arrives) or ``"thesis"``
(:class:`~stream.live.selector.ThesisParams`: the thesis' rule made causal, handed each frame
once it is labelled and scored). Either way an event carries
the key frame's cluster and score (-1 and None when the key was decided before
the first model), and with ``config.candidates`` the selector's provisional keys
come first as :class:`~stream.live.events.CandidateEvent` values, each later
confirmed by its keyframe event or withdrawn by a
:class:`~stream.live.events.RetractEvent`.

Every ``refit_every`` frames (after a warm-up of ``warmup`` frames, all of
which are then labelled too), the :class:`~stream.live.model.OnlineModel`
learns from the frames since the last refit (running standardisation,
IncrementalPCA, MiniBatchKMeans with carried centres: see its module). A
refit runs on the processor's :class:`~stream.live.model.Fitter` (in the
caller's thread by default; the monitor's runs them on a worker thread, off
the frame path) while frames go on being labelled with the current model;
the new model takes effect ``handover`` frames later, at a fixed frame. If
the fit is not done by then, the processor waits for it there (counted in
``fit_waits``): the labels never depend on how fast the machine is.

Refits and hand-overs happen at fixed frame counts and every per-frame step
is elementwise, so the events do not depend on how frames are batched:
feeding a file in one call or frame by frame over a socket gives the same
events. Positions are rounded to float32 on the way in, as they are on the wire.

Memory is bounded: the frames since the last refit, a
:class:`~stream.live.ring.FrameRing` of recent frames (for the poses of pending
keyframes), the model, the selector's frames since its last committed key
(at most ``max_span`` and ``max_latency`` worth).

Events are :class:`~stream.live.events.LiveEvent` values (keyframes, and candidates
and retractions when they are on); ``to_json()`` is the wire protocol's object.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton
from stream.features.lri import LRI
from stream.features.lri import compile_now as compile_lri
from stream.live.candidates import CANDIDATE, Verdict
from stream.live.config import ProcessorConfig
from stream.live.events import CandidateEvent, KeyframeEvent, LiveEvent, RetractEvent
from stream.live.keyer import compile_now
from stream.live.model import Fitter, InlineFitter, ModelState, OnlineModel
from stream.live.model import warm_up as _import_sklearn
from stream.live.observations import Labelled, Observation, Refitted, Scored
from stream.live.poses import event_poses
from stream.live.ring import FrameRing
from stream.live.segments import Closed
from stream.live.selector import LIVE_SELECTORS, Decision, LiveSelector
from stream.selection.cosine import cosine_turn

__all__ = [
    "MAX_PROCESSOR_BYTES",
    "KeyframeProcessor",
    "ProcessorConfig",
    "RING_SLACK",
    "SELECTORS",
    "warm_up",
]

SELECTORS = tuple(LIVE_SELECTORS)
_INLINE = InlineFitter()
_FROZEN: list[bool] = []  # warm_up froze the collector's view once


def warm_up(until: threading.Event | None = None) -> None:
    """Import scikit-learn (:func:`stream.live.model.warm_up`) and load the compiled loops (the
    keyer's and a lone frame's LRI: :func:`stream.live.keyer.compile_now`,
    :func:`stream.features.lri.compile_now`) now, about a second, so that a live stream's first
    frames do not wait for them; then move every object made so far into the garbage collector's
    permanent generation (``gc.freeze``). The imports leave about 170,000 objects the collector
    would scan at each full collection: one every 100,000 frames or so of events, 70 to 80 ms each
    (a stall of that length at 120 Hz), 1 ms once they are frozen. Once per process: objects frozen
    are never collected as cycles, so a process that warms up again (a test suite, a notebook)
    does not freeze what it made since. With ``until``, it stops between those steps once that is
    set: a monitor told to stop while it warms up ends without the rest (what it still processes
    then loads what it needs as it goes)."""
    for step in (_import_sklearn, compile_now, compile_lri, _freeze):
        if until is not None and until.is_set():
            return
        step()


def _freeze() -> None:
    if not _FROZEN:
        gc.freeze()
        _FROZEN.append(True)


#: Largest buffers one processor may allocate (31 joints at 120 Hz take about 1 MiB).
MAX_PROCESSOR_BYTES = 256 << 20
#: Frames the ring holds beyond the longest wait of a pending keyframe (its latency, the
#: label's persistence and the chunk being labelled): the score's one-frame look-ahead, the
#: two frames of the tail, and rounding of the frame counts, with room to spare.
RING_SLACK = 8
_UNKNOWN = np.zeros(0)  # the labels and scores handed to a selector that reads them from the ring
#: About how many frames' LRI features are computed in one call: the chunks between refits and
#: hand-overs are often 30 frames, and a call per chunk made LRI a sixth of the processor's time.
#: Blocks are whole refit intervals (so a chunk never straddles two: 480 frames at 120 Hz); at
#: 1,024 frames the arrays left the cache and the processor was slower than with a call per chunk.
_LRI_FRAMES = 512


class KeyframeProcessor:
    """One stream's live keyframe picker. ``learn_many`` / ``learn_one`` feed
    it frames in sequence order and return the events they complete;
    ``flush`` ends the stream.

    ``clock()`` gives seconds (default :func:`time.perf_counter`): the arrival
    time of frames given none, and the end of an event's ``latency_ms``.
    ``rotations``: the stream's frames carry local rotations, which ``learn_many``
    takes and the key and candidate events carry (``pose_rotations``).
    ``watched``: it also keeps what a viewer shows of it (every labelled frame, every score, every
    refit) as :mod:`~stream.live.observations` values, which :meth:`observed` hands over.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        fps: float,
        stream: str = "",
        config: ProcessorConfig | None = None,
        instance: int = 0,
        max_bytes: int = MAX_PROCESSOR_BYTES,
        clock: Callable[[], float] = time.perf_counter,
        fitter: Fitter | None = None,
        rotations: bool = False,
        watched: bool = False,
    ) -> None:
        self.config = c = config or ProcessorConfig()
        self.skeleton, self.fps, self.stream, self.instance, self.clock = skeleton, float(fps), stream, instance, clock
        self.lri = LRI(skeleton, compiled=True)  # the live warm-up loads its loops (numba) anyway
        d = self.lri.n_features
        self.refit_every, self.warmup, self.latency_frames = c.frames(self.fps)
        self._lri_block = self.refit_every * max(1, _LRI_FRAMES // self.refit_every)
        lookback = c.kind.lookback(c.selector)
        ring_size = self.latency_frames + lookback + self.refit_every + self.warmup + RING_SLACK
        batch = max(self.warmup, self.refit_every)
        # the two buffers that grow with rate and joints: the rows since the last refit, the ring of frames
        self.memory_bytes = 8 * d * batch + FrameRing.bytes_for(ring_size, skeleton.n_joints, rotations)
        if d == 0:
            raise ValueError(f"its {skeleton.n_joints} joints give no LRI features (too few joints)")
        if self.memory_bytes > max_bytes:
            raise ValueError(
                f"{skeleton.n_joints} joints at {self.fps:g} Hz need {self.memory_bytes / 2**20:.0f} MiB "
                f"of buffers, over the limit of {max_bytes / 2**20:.0f} MiB"
            )
        m = c.model
        stride = max(int(round(self.fps / m.fit_rate)), 1)
        self.model = OnlineModel(d, m.k, min(m.max_components, self.warmup), m.variance, m.seed, stride)
        self.state: ModelState | None = None  # the model frames are labelled with (None: before the first fit)
        self.fitter = fitter or InlineFitter()
        # frames from a refit to the frame its model takes effect at (0: at once)
        self.handover = max(0, min(self.refit_every - 1, int(round(m.handover * self.fps))))
        self._next: tuple[object, int] | None = None  # (the pending fit's future, frames until it takes effect)
        self.fit_waits = 0  # hand-overs whose fit was not done in time
        self.fit_wait_s = 0.0  # and how long they waited
        self.selector: LiveSelector | None = None  # made at the first frame (the error selector needs its height)
        self._fitted_at = -1  # the frame whose arrival brought the first model: labelled decisions wait for it
        # frames since the last refit (raw features), bounded by max(warmup, refit_every)
        self._fit_rows = np.empty((batch, d))
        self._fit_n = 0
        # frames waiting for the first model: (features, seq) chunks
        self._backlog: list[tuple[NDArray, NDArray]] = []
        # the last two frames' raw features, for the cosine score across chunks
        self._tail_x = np.zeros((0, d))
        self._tail_seq = np.zeros(0, dtype=np.int64)
        self._tail_label = np.zeros(0, dtype=np.intp)
        self.ring = FrameRing(ring_size, skeleton.n_joints, rotations)
        self.last_seq = -1
        self.frames = self.events = 0
        self.watched = watched
        self._seen: list[Observation] = []  # what a viewer shows, when watched

    @property
    def pca_dims(self) -> int:
        return 0 if self.state is None else self.state.pca_dims

    @property
    def centres(self) -> NDArray:
        return np.zeros((self.config.model.k, 0)) if self.state is None else self.state.centres

    @property
    def refits(self) -> int:
        """Refits in effect (a fit still waiting for its hand-over frame is not counted)."""
        return 0 if self.state is None else self.state.refits

    def held_bytes(self) -> int:
        """Bytes of frame data held now (the rows since the refit, the ring, the backlog, the tail)."""
        backlog = sum(x.nbytes + s.nbytes for x, s in self._backlog)
        return self._fit_rows.nbytes + self.ring.nbytes + backlog + self._tail_x.nbytes + self._tail_seq.nbytes

    # -- public API -----------------------------------------------------------------------

    def observed(self) -> list[Observation]:
        """What a viewer shows of the frames learnt since the last call, in order (always [] for a
        processor that is not ``watched``)."""
        out, self._seen = self._seen, []
        return out

    def learn_one(self, positions: NDArray, seq: int | None = None, arrival: float | None = None) -> list[LiveEvent]:
        """One frame (J, 3); ``seq`` defaults to the next one."""
        return self.learn_many(
            np.asarray(positions)[None], None if seq is None else [seq], None if arrival is None else [arrival]
        )

    def learn_many(self, positions: NDArray, seq=None, arrival=None, rotations=None) -> list[LiveEvent]:
        """Frames (n, J, 3) in increasing ``seq`` order (default: consecutive after the
        last); ``arrival`` (n,) clock seconds, default now; ``rotations`` (n, J, 4) local
        unit quaternions, kept for the events by a processor made with ``rotations=True``.
        Returns events, in the order they were decided."""
        positions = np.asarray(positions, dtype=np.float32)
        n = len(positions)
        if n == 0:
            return []
        if not np.isfinite(positions).all():  # 2 us for a frame or a message, where a float64 sum took 3 to 4
            raise ValueError("positions contain nan or inf")
        seq = np.arange(self.last_seq + 1, self.last_seq + 1 + n) if seq is None else np.asarray(seq, dtype=np.int64)
        # compared as slices: np.diff and np.any took 6 us a frame, a tenth of a frame's processing
        if seq[0] <= self.last_seq or (n > 1 and (seq[1:] <= seq[:-1]).any()):
            raise ValueError("frames must come in increasing seq order")
        arrival = np.full(n, self.clock()) if arrival is None else np.asarray(arrival, dtype=np.float64)
        if self.selector is None:
            c = self.config
            delay = None if c.candidates is None else c.candidates.delay
            self.selector = c.kind.for_stream(
                self.skeleton, self.fps, c.selector, self.latency_frames, positions[0], delay
            )
        self.last_seq = int(seq[-1])
        self.frames += n
        events: list[LiveEvent] = []
        i = 0
        lo = hi = 0  # the frames whose features are in `block` (each frame's are its own: blocks change no bit)
        block = _UNKNOWN
        while i < n:  # split at refits and hand-overs, which fall at fixed frame counts
            target = self.refit_every if self.state is not None else self.warmup
            j = min(n, i + target - self._fit_n)
            if self._next is not None:
                j = min(j, i + self._next[1])
            # chunks are short enough that the ring keeps pending keyframes
            self.ring.put(seq[i:j], positions[i:j], arrival[i:j], None if rotations is None else rotations[i:j])
            if j > hi:  # a block at a time: small arrays stay in cache, few calls
                lo, hi = i, min(n, i + max(self._lri_block, j - i))
                block = self.lri(positions[lo:hi].astype(np.float64))
            x = block[i - lo : j - lo]
            self._fit_rows[self._fit_n : self._fit_n + (j - i)] = x
            self._fit_n += j - i
            if self.state is not None:
                events += self._label(x, seq[i:j])
            else:
                self._backlog.append((x, seq[i:j]))
            if self._next is not None:  # the frames after this chunk are labelled by the new model
                future, left = self._next
                self._next = (future, left - (j - i))
                if left == j - i:
                    self._hand_over(int(seq[j - 1]))
            if self._fit_n == target:
                if self.state is None:
                    self._fitted_at = int(seq[j - 1])
                    self._refit(int(seq[j - 1]), at_once=True)  # start-up: the backlog waits for it
                    events += self._label_backlog()
                else:
                    self._refit(int(seq[j - 1]), in_hand=n - j >= self.handover)
            if not self.selector.labelled:  # on arrival: after labelling, so the key frames' labels are known
                events += self._events(self.selector.push(seq[i:j], _UNKNOWN, _UNKNOWN, self.ring))
            i = j
        return events

    def flush(self) -> list[LiveEvent]:
        """End of stream: label what waits, close the open segment."""
        events: list[LiveEvent] = []
        if self.state is None and self._fit_n >= max(self.config.model.k, 2):
            self._fitted_at = self.last_seq
            self._refit(self.last_seq, at_once=True)  # a stream shorter than the warm-up: fit on what there is
            events += self._label_backlog()
        if self.selector is None:
            return events
        if self.state is not None and len(self._tail_seq):
            # the last frame has no successor: it is labelled with an unknown score
            last, label, score = self._tail_seq[-1:], self._tail_label[-1:], np.array([np.nan])
            self.ring.mark(last, label, score)
            if self.selector.labelled:
                events += self._events(self.selector.push(last, label, score, self.ring, last=True))
            self._tail_seq = self._tail_seq[:0]
        if not self.selector.labelled:
            last = np.array([self.last_seq])
            events += self._events(self.selector.push(last, _UNKNOWN, _UNKNOWN, self.ring, last=True))
        events += self._events(self.selector.flush(self.last_seq, self.ring))
        return events

    # -- the model ------------------------------------------------------------------------------

    def _refit(self, seq: int, at_once: bool = False, in_hand: bool = False) -> None:
        """Start a refit on the rows since the last one (copied: the buffer fills again meanwhile);
        its model takes effect after ``handover`` more frames, or now. A fit that is needed now, or
        whose hand-over frame is in hand already, runs in this thread: the processor would wait for
        it within this call anyway (at ``--speed 0``, every refit), and handing it to a worker would
        only add the switches between threads."""
        rows = self._fit_rows[: self._fit_n].copy()
        self._fit_n = 0
        model = self.model
        fitter = _INLINE if at_once or in_hand else self.fitter
        self._next = (fitter.submit(lambda: model.learn(rows)), self.handover)
        if at_once or self.handover == 0:
            self._hand_over(seq, counted=not at_once)

    def _hand_over(self, seq: int, counted: bool = True) -> None:
        """The pending fit's model is the one from after frame ``seq`` on: wait for it if need be."""
        assert self._next is not None
        future = self._next[0]
        self._next = None
        if counted and not future.done():  # type: ignore[attr-defined]
            t0 = self.clock()
            self.state = future.result()  # type: ignore[attr-defined]
            self.fit_waits += 1
            self.fit_wait_s += self.clock() - t0
        else:
            self.state = future.result()  # type: ignore[attr-defined]
        if self.watched:
            self._seen.append(Refitted(self.stream, seq, self.state.centres))

    def _label_backlog(self) -> list[LiveEvent]:
        if not self._backlog:
            return []
        backlog, self._backlog = self._backlog, []
        return self._label(np.concatenate([b[0] for b in backlog]), np.concatenate([b[1] for b in backlog]))

    # -- per frame ------------------------------------------------------------------------------

    def _label(self, x: NDArray, seq: NDArray) -> list[LiveEvent]:
        """Project, label and score frames; push those whose score is known to a selector that
        needs labels."""
        assert self.selector is not None
        t = len(self._tail_seq)
        xs = np.concatenate([self._tail_x, x])
        seqs = np.concatenate([self._tail_seq, seq])
        assert self.state is not None
        y = self.state.project(xs)
        labels = self.state.assign(y)
        labels[:t] = self._tail_label  # a frame keeps the label it got when it came
        scores = np.full(len(y), np.nan)
        if len(y) >= 3:
            scores[1:-1] = cosine_turn(y)  # the thesis' S on consecutive difference vectors
        # the tail holds up to two earlier frames: the newer one still waits for its score, the
        # older (if two) was pushed already and only gives the difference vector
        ready = slice(1 if t == 2 else 0, len(y) - 1)
        self.ring.mark(seqs[ready], labels[ready], scores[ready])
        self.ring.label[self.ring.slot(int(seqs[-1]))] = labels[-1]  # the newest frame: its label, not yet its score
        decided: list[Decision] = []
        if self.selector.labelled:
            decided = self.selector.push(seqs[ready], labels[ready], scores[ready], self.ring)
        if self.watched:
            positions = self.ring.positions[self.ring.slots(seq)]
            self._seen.append(Labelled(self.stream, seq, positions, y[t:], labels[t:], self.state.pca_dims))
            self._seen.append(Scored(self.stream, seqs[ready], scores[ready]))
        self._tail_x, self._tail_seq, self._tail_label = xs[-2:], seqs[-2:], labels[-2:]
        return self._events(decided)

    def _events(self, decided: list[Decision]) -> list[LiveEvent]:
        if not decided:
            return []
        now = self.clock()
        events: list[LiveEvent] = []
        ring = self.ring
        assert self.selector is not None
        wait = self._fitted_at if self.selector.labelled else -1  # labelled decisions come with the first model
        # what the events say of their frames, gathered at once: one array operation each
        seqs = np.array([d.seq for d in decided], dtype=np.int64)
        slots = ring.slots(seqs)
        assert np.array_equal(ring.seq[slots], seqs), "keyframe left the ring before it was emitted"
        known = zip(ring.arrival[slots].tolist(), ring.label[slots].tolist(), ring.score[slots].tolist())
        posed = [slot for d, slot in zip(decided, slots.tolist()) if not isinstance(d, Verdict) or d.kind == CANDIDATE]
        poses = iter(event_poses(ring.positions, ring.rotations, posed))
        for d, (arrival, label, frame_score) in zip(decided, known):
            at = int(max(d.decided if isinstance(d, Closed) else d.at, wait))
            latency_frames = at - int(d.seq)
            latency_ms = round((now - arrival) * 1000.0, 3)
            cluster, score = self._known(d, at, label, frame_score)
            t = d.seq / self.fps
            if isinstance(d, Verdict) and d.kind == CANDIDATE:
                pose, rots = next(poses)
                said = (cluster, score, latency_frames, latency_ms, pose, rots, arrival)
                events.append(CandidateEvent(self.stream, self.instance, d.id, d.seq, t, *said))
            elif isinstance(d, Verdict):
                late = (latency_frames, latency_ms, arrival)
                events.append(RetractEvent(self.stream, self.instance, d.id, d.seq, t, *late))
            else:
                pose, rots = next(poses)
                events.append(
                    KeyframeEvent(
                        stream=self.stream,
                        instance=self.instance,
                        seq=int(d.seq),
                        time=t,
                        cluster=cluster,
                        score=score,
                        segment_start=int(d.start),
                        segment_end=int(d.end),
                        latency_frames=latency_frames,
                        latency_ms=latency_ms,
                        pose=pose,
                        candidate=d.candidate,
                        moved=int(d.moved),
                        pose_rotations=rots,
                        arrival=arrival,
                    )
                )
        self.events += sum(isinstance(e, KeyframeEvent) for e in events)
        return events

    def _known(self, d: Decision, at: int, label: int, score: float) -> tuple[int, float | None]:
        """The cluster and score of a decision's frame (its ``label`` and ``score`` in the ring now) as
        they were known when frame ``at`` arrived: (-1, None) before the first model; the score once
        the frame after it had arrived too (so they do not depend on how frames were batched)."""
        assert self.selector is not None
        if isinstance(d, Closed) and self.selector.labelled:  # decided on labelled frames
            return int(d.cluster), None if math.isnan(d.score) else round(float(d.score), 6)
        if self._fitted_at < 0 or at < self._fitted_at:
            return -1, None
        score = score if d.seq < at else math.nan
        return label, None if math.isnan(score) else round(score, 6)
