"""The monitor's core: route decoded messages to one processor per stream, count everything.

No sockets, no callbacks, in the manner of h11: :meth:`Monitor.handle` takes what the sources
decoded, ``(message or ProtocolError, arrival)`` items (:data:`~stream.live.ports.Item`), and
returns what they made as values, an :class:`~stream.live.observations.Output`: the live events,
and in order everything else the adapters take (the skeletons and frames it accepted, which a
recorder writes; what a viewer shows, when the monitor is ``watched``; the lines the user should
read). The loop (:mod:`stream.loop`) hands each adapter its share (:class:`stream.roles.Roles`).
Tests and the socket loop drive the same code. Its one clock is the one it is given, and its
refits run on the fitter it is given (in the caller's thread by default: a thread belongs to
whoever runs the loop, who closes it).

A stream's processor is created when its skeleton arrives and replaced when
the stream's instance id (a new replay) or skeleton changes. Nothing is
dropped without being counted:

- ``decode_errors``: not our protocol (garbage, wrong sizes, nan or inf);
- ``no_skeleton``: frames of a stream (or of a new instance) whose skeleton
  has not arrived yet: a late subscriber loses at most a second of them;
- ``unknown_skeleton``: frames naming another skeleton than the stream's;
- ``late``: frames whose seq is not after the last one processed
  (out of order or repeated);
- ``gaps``: frames missing between two processed ones (by seq);
- ``refused``: valid skeletons the monitor cannot take (each once, not its
  re-sends): too few joints for features, buffers over the processor's limit
  (many joints at a high rate), a delay bound the rate cannot keep, more than
  :data:`MAX_STREAMS` streams or :data:`MEMORY_BUDGET` bytes of buffers in all;
  and the frames of a stream whose skeleton was refused, said with the reason;
- ``errors``: a stream's processor raised while learning (an input it
  cannot handle, or a bug): the line is printed with the error, and
- ``restarts``: the stream's processor is made anew from the skeleton it has
  and takes the frames after the batch that failed (VMC and LSL senders send
  no skeleton of their own, so waiting for one would lose the take): those
  frames and the keys of the open segment are lost, committed keys stand;
- ``released``: streams a source gave up (another monitor runs them now: :mod:`stream.cluster`),
  forgotten without being ended;
- ``unprocessed``: frames still waiting in a source when the monitor stopped
  (:func:`stream.loop.serve` winds down: it processes what is queued first,
  for a bounded time, and counts what it could not).

Whatever a peer sends, the monitor goes on: decoders raise only
:class:`~replay.wire.ProtocolError`, and the processor's own failures
are caught here, per stream.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from replay.wire import EndMessage, FrameMessage, FramesMessage, ProtocolError, SkeletonMessage
from stream.live.events import CandidateEvent, KeyframeEvent, LiveEvent
from stream.live.histogram import LatencyHistogram
from stream.live.model import Fitter, InlineFitter
from stream.live.observations import Accepted, Arrived, Emitted, Ended, Observation, Output, Problem, Timed
from stream.live.pending import Batch, Which
from stream.live.ports import Item, Release
from stream.live.processor import MAX_PROCESSOR_BYTES, KeyframeProcessor, ProcessorConfig

__all__ = ["MAX_STREAMS", "MEMORY_BUDGET", "Counts", "LatencyHistogram", "Monitor"]

#: Streams one monitor runs at once, and the buffers all their processors may hold together.
MAX_STREAMS = 256
MEMORY_BUDGET = 2 << 30
#: Seconds of a stream's recent batches its viewed rate is measured over (:meth:`_Stream.rate`).
RATE_SECONDS = 0.5


@dataclass
class Counts:
    frames: int = 0
    gaps: int = 0
    decode_errors: int = 0
    no_skeleton: int = 0
    unknown_skeleton: int = 0
    late: int = 0
    resets: int = 0
    refused: int = 0
    errors: int = 0
    restarts: int = 0
    ended: int = 0
    events: int = 0
    candidates: int = 0
    retracts: int = 0
    released: int = 0
    unprocessed: int = 0

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class _Stream:
    name: str
    instance: int
    skeleton_id: int
    processor: KeyframeProcessor
    header: SkeletonMessage  # the skeleton it was made from (a restart makes the processor anew from it)
    rotations: bool = False  # its frames carry local rotations
    last_seq: int = -1
    ended: bool = False
    frames: int = 0
    events: int = 0
    first_time: float = math.nan  # arrival of its first processed frame (perf_counter s)
    last_time: float = math.nan  # when its latest frames were processed
    # (when a batch was processed, the stream's frames by then) of its recent batches, when watched
    recent: deque[tuple[float, int]] = field(default_factory=lambda: deque(maxlen=1024))

    def rate(self, done: float, n: int) -> float:
        """Frames per second over the last :data:`RATE_SECONDS` or a little more, for a batch of ``n``
        frames processed at ``done``: the frames since the newest earlier batch at least that old,
        over the time since it; nan until the stream's batches span that long (or fill the record of
        them). Two batches processed back to back (microseconds apart) made a rate of one batch over
        the gap between them spike to thousands of frames/s, and the viewer's plot, scaled to the
        spike, lost its line."""
        recent = self.recent
        while len(recent) > 1 and done - recent[1][0] >= RATE_SECONDS:
            recent.popleft()
        then, before = recent[0] if recent else (done, 0)
        recent.append((done, self.frames + n))
        elapsed = done - then
        steady = elapsed >= RATE_SECONDS or len(recent) == recent.maxlen  # 1,024 batches: a steady count too
        return (self.frames + n - before) / elapsed if steady and elapsed > 0 else math.nan


class Monitor:
    """Many streams, one processor each. :meth:`handle` takes decoded items and returns an
    :class:`~stream.live.observations.Output`: the live events they made (keyframes, candidates and
    retractions, in order) and the observations, problems included (rate-limited). ``watched``:
    its processors also say what a viewer shows (labelled frames, scores, refits), and it times
    every batch; ``clock()`` gives seconds (perf_counter: the sources' arrival stamps) for the
    processing latency; ``fitter`` runs every stream's refits (default: in the caller's thread;
    the loop's owner gives a :class:`~stream.live.model.ThreadFitter`, off the frame path)."""

    WARN_FIRST = 10  # problems of one kind said in full before they are only counted

    def __init__(
        self,
        config: ProcessorConfig | None = None,
        *,
        watched: bool = False,
        fitter: Fitter | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.config = config or ProcessorConfig()
        self.fitter = fitter or InlineFitter()
        self.watched = watched
        self.clock = clock
        self.counts = Counts()
        self.latency = LatencyHistogram()
        self.streams: dict[str, _Stream] = {}
        self._warned: dict[str, int] = {}
        self._refused: dict[str, tuple[int, int, str]] = {}  # stream -> (instance, skeleton id, why)
        self._output = Output()

    # -- input ------------------------------------------------------------------------------------

    def handle(self, items: Iterable[Item]) -> Output:
        """Decoded messages and decode errors as ``(item, arrival)`` pairs, in arrival order; what
        they made: the live events, in the order they were decided, and the observations. An error
        is counted in ``decode_errors`` and its line is a :class:`~stream.live.observations.Problem`."""
        pending: dict[str, Batch] = {}
        for msg, arrival in items:
            if isinstance(msg, FrameMessage):
                self._frame(msg, arrival, pending)
            elif isinstance(msg, FramesMessage):
                self._frames(msg, arrival, pending)
            elif isinstance(msg, SkeletonMessage):
                self._process(pending)  # frames before a reset belong to the old processor
                pending = {}
                self._skeleton(msg)
            elif isinstance(msg, EndMessage):
                self._process(pending)
                pending = {}
                self._end(msg)
            elif isinstance(msg, ProtocolError):
                self._bad(msg)
            elif isinstance(msg, Release):
                self._process(pending)
                pending = {}
                self._release(msg.streams)
        self._process(pending)
        return self._take()

    def _take(self) -> Output:
        out, self._output = self._output, Output()
        return out

    def _observe(self, observation: Observation) -> None:
        self._output.observations.append(observation)

    def _bad(self, error: ProtocolError) -> None:
        self.counts.decode_errors += 1
        self._problem("decode", f"bad message: {error}")

    def _problem(self, kind: str, line: str) -> None:
        n = self._warned.get(kind, 0) + 1
        self._warned[kind] = n
        if n <= self.WARN_FIRST:
            self._observe(
                Problem(line if n < self.WARN_FIRST else f"{line} (further {kind} problems are only counted)")
            )

    def _skeleton(self, msg: SkeletonMessage) -> None:
        s = self.streams.get(msg.stream)
        if s is not None and s.instance == msg.instance and s.skeleton_id == msg.skeleton_id:
            return  # the periodic re-send
        refused = self._refused.get(msg.stream)
        if s is None and refused is not None and refused[:2] == (msg.instance, msg.skeleton_id):
            return  # the re-send of a skeleton refused already
        if s is None and len(self.streams) >= MAX_STREAMS:
            self._refuse(msg, f"the monitor runs {MAX_STREAMS} streams already")
            return
        try:
            processor = self._processor(msg)
        except ValueError as e:
            self._refuse(msg, f"skeleton refused: {e}")
            return
        self._refused.pop(msg.stream, None)
        if s is not None:
            self.counts.resets += 1
            what = "skeleton" if s.instance == msg.instance else "replay"
            self._observe(Problem(f"stream {msg.stream!r}: new {what} (instance {msg.instance}), starting over"))
        self.streams[msg.stream] = _Stream(msg.stream, msg.instance, msg.skeleton_id, processor, msg, msg.rotations)
        self._observe(Accepted(msg))

    def _refuse(self, msg: SkeletonMessage, why: str) -> None:
        self.counts.refused += 1
        if len(self._refused) >= MAX_STREAMS:  # bounded whatever a peer names: the oldest is forgotten
            del self._refused[next(iter(self._refused))]
        self._refused[msg.stream] = (msg.instance, msg.skeleton_id, why)
        self._problem("refused", f"stream {msg.stream!r}: {why}")

    def _processor(self, msg: SkeletonMessage) -> KeyframeProcessor:
        """A processor for ``msg``'s stream, within what the other streams leave of the memory budget."""
        used = sum(t.processor.memory_bytes for name, t in self.streams.items() if name != msg.stream)
        processor = KeyframeProcessor(
            msg.skeleton,
            msg.fps,
            msg.stream,
            self.config,
            instance=msg.instance,
            max_bytes=min(MAX_PROCESSOR_BYTES, MEMORY_BUDGET - used),
            clock=self.clock,
            fitter=self.fitter,
            rotations=msg.rotations,
            watched=self.watched,
        )
        return processor

    def _frame(self, msg: FrameMessage, arrival: float, pending: dict[str, Batch]) -> None:
        s = self._accepting(msg, 1, msg.positions.shape[0])
        if s is None:
            return
        if msg.seq <= s.last_seq:
            self.counts.late += 1
            self._problem("late", f"stream {msg.stream!r}: frame {msg.seq} after {s.last_seq} (late or repeated)")
            return
        if s.last_seq >= 0 and msg.seq > s.last_seq + 1:
            self.counts.gaps += msg.seq - s.last_seq - 1
        s.last_seq = msg.seq
        pending.setdefault(msg.stream, Batch()).one(msg.positions, msg.seq, arrival, msg.rotations)

    def _frames(self, msg: FramesMessage, arrival: float, pending: dict[str, Batch]) -> None:
        """A batched message: the checks of :meth:`_frame` once for all its frames (the ones not
        after the last processed are late, the rest go on)."""
        n = len(msg.positions)
        first, last = msg.seq, msg.seq + n - 1
        s = self._accepting(msg, n, msg.positions.shape[1])
        if s is None:
            return
        skip = max(0, min(n, s.last_seq - first + 1))
        if skip:
            self.counts.late += skip
            self._problem(
                "late",
                f"stream {msg.stream!r}: frames {first}-{first + skip - 1} after {s.last_seq} (late or repeated)",
            )
            if skip == n:
                return
        if s.last_seq >= 0 and first + skip > s.last_seq + 1:
            self.counts.gaps += first + skip - s.last_seq - 1
        s.last_seq = last
        seq = np.arange(first + skip, last + 1, dtype=np.int64)
        q = None if msg.rotations is None else msg.rotations[skip:]
        pending.setdefault(msg.stream, Batch()).block(msg.positions[skip:], seq, np.full(len(seq), arrival), q)

    def _accepting(self, msg: FrameMessage | FramesMessage, n: int, joints: int) -> _Stream | None:
        """The stream that takes ``msg``'s ``n`` frames of ``joints`` joints, or None when they are
        refused (counted and said): no skeleton for them yet, another skeleton, other joints, or
        rotations that are not what the skeleton said."""
        s = self.streams.get(msg.stream)
        what = Which(msg.seq, n)  # said only when refused
        refused = self._refused.get(msg.stream)
        if s is None and refused is not None and refused[0] == msg.instance:
            self.counts.refused += n  # its skeleton came, and was refused: said once with the reason
            self._problem("refused-frames", f"stream {msg.stream!r}: {what} refused with its skeleton ({refused[2]})")
            return None
        if s is None or s.instance != msg.instance:
            self.counts.no_skeleton += n
            self._problem("skeleton", f"stream {msg.stream!r}: {what} before its skeleton (waiting for it)")
            return None
        if msg.skeleton_id != s.skeleton_id:
            self.counts.unknown_skeleton += n
            name = "names" if n == 1 else "name"
            self._problem("skeleton_id", f"stream {msg.stream!r}: {what} {name} unknown skeleton {msg.skeleton_id}")
            return None
        if joints != s.processor.skeleton.n_joints:
            self.counts.decode_errors += 1
            has = "has" if n == 1 else "have"
            self._problem(
                "decode",
                f"stream {msg.stream!r}: {what} {has} {joints} joints, the skeleton {s.processor.skeleton.n_joints}",
            )
            return None
        carried = msg.rotations is not None
        if carried != s.rotations:
            self.counts.decode_errors += 1
            says = "says its frames carry rotations" if s.rotations else "says nothing of rotations"
            has = "has" if carried else "lacks"
            self._problem("decode", f"stream {msg.stream!r}: {what} {has} rotations; its skeleton {says}")
            return None
        return s

    def _release(self, streams: Sequence[str]) -> None:
        """Forget ``streams`` without ending them: they end here (for the taps), with no events."""
        for name in streams:
            s = self.streams.pop(name, None)
            if s is None:
                continue
            self.counts.released += 1
            if not s.ended:
                self._observe(Ended(name, released=True))

    def _end(self, msg: EndMessage) -> None:
        s = self.streams.get(msg.stream)
        if s is None or s.instance != msg.instance or s.ended:
            return
        s.ended = True
        self.counts.ended += 1
        processor = s.processor
        events = self._guarded(s, processor.flush)
        self._output.observations += processor.observed()
        if events is not None:
            self._emit(s, events)  # the last keyframes, before the end
        self._observe(Ended(msg.stream))

    def _process(self, pending: dict[str, Batch]) -> None:
        for name, b in pending.items():
            s = self.streams[name]
            positions, seq, arrival, rotations = b.arrays()
            self._observe(Arrived(name, seq, positions, rotations))
            lost = Which(int(seq[0]), int(seq[-1] - seq[0] + 1))
            processor = s.processor
            events = self._guarded(s, lambda: processor.learn_many(positions, seq, arrival, rotations), lost)
            self._output.observations += processor.observed()
            if events is None:
                continue
            done = self.clock()
            latency = done - arrival
            self.latency.add(latency)
            if self.watched:
                self._observe(Timed(name, seq, latency * 1e3, s.rate(done, b.n)))
            if s.frames == 0:
                s.first_time = float(arrival[0])
            s.last_time = done
            n = b.n
            s.frames += n
            self.counts.frames += n
            self._emit(s, events)

    def _guarded(self, s: _Stream, work, lost: Which | None = None):
        """``work()``, or None when the stream's processor raised: counted and said in one line, and
        the stream's processor made anew from its skeleton, to take the frames after the ``lost``
        ones (None: the stream's end, after which there are none)."""
        try:
            return work()
        except Exception as e:  # the monitor outlives any one stream's failure
            self.counts.errors += 1
            what = f"stream {s.name!r}: processing failed ({type(e).__name__}: {e})"
            if lost is None:
                self._problem("errors", f"{what} at its end; its last keys are lost")
                return None
            try:
                s.processor = self._processor(s.header)
            except ValueError as refused:  # the budget the other streams left has shrunk since
                self._problem("errors", f"{what}; not restarted ({refused}): dropped until its next skeleton")
                if self.streams.get(s.name) is s:
                    del self.streams[s.name]
                return None
            self.counts.restarts += 1
            self._problem("errors", f"{what}; {lost} lost, restarted from the next with the skeleton it has")
            return None

    def _emit(self, s: _Stream, events: list[LiveEvent]) -> None:
        if events:
            keys = sum(isinstance(e, KeyframeEvent) for e in events)
            candidates = sum(isinstance(e, CandidateEvent) for e in events)
            s.events += keys
            self.counts.events += keys
            self.counts.candidates += candidates
            self.counts.retracts += len(events) - keys - candidates
            self._observe(Emitted(events))

    # -- reporting ----------------------------------------------------------------------------------

    def summary(self) -> str:
        """One line: the counts and the processing latency."""
        c = self.counts.as_dict()
        p50, p99 = self.latency.quantile(0.5), self.latency.quantile(0.99)
        parts = [f"{k} {v}" for k, v in c.items()]
        parts.append(f"latency p50 {p50 * 1e3:.3f} ms p99 {p99 * 1e3:.3f} ms" if self.latency.n else "latency -")
        parts.append(f"streams {len(self.streams)}")
        return ", ".join(parts)

    def end_all(self) -> Output:
        """End every stream still open, as if its sender had said so (a recorder finishes its take):
        their last events, and their ends."""
        for s in list(self.streams.values()):
            if not s.ended:
                self._end(EndMessage(s.name, s.instance, s.last_seq))
        return self._take()

    def all_ended(self) -> bool:
        return bool(self.streams) and all(s.ended for s in self.streams.values())
