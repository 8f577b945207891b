"""Which frames become keyframes: the live selectors, behind one protocol.

The processor labels and scores every frame (cluster, cosine turn) and hands frames to
its :class:`LiveSelector`, which returns what it decided: committed keyframes as
:class:`~stream.live.segments.Closed` values and, with candidates on, the
:class:`~stream.live.candidates.Verdict` values that announce and retract provisional
keys (a committed key's confirm is its ``Closed``, which names its candidate). A selector
that needs labels (``labelled``) is handed frames once their label and score are known;
one that does not is handed each frame as it arrives, so its delay bound counts from the
frame's arrival. Two are registered in :data:`LIVE_SELECTORS`:

- ``"error"`` (:class:`ErrorSelector`, the default): the
  :class:`~stream.live.keyer.Keyer` on the joint positions, the keys of
  least linear-reconstruction error for their number, each key costing
  ``key_error`` (a fraction of body height): a key must save the squared
  error of one second of every joint off by that much. Measured on the
  shared data (``make eval``), its error is within a few per cent of the
  exact optimum with as many keys at ``--max-latency 1``.
- ``"thesis"`` (:class:`ThesisSelector`): the thesis' rule made causal: the
  :class:`~stream.live.segments.Segmenter` cuts the stream into runs of one
  cluster, and each run's frame with the lowest cosine score is its key.

Each selector owns its parameters, a frozen value beside it (:class:`ErrorParams`: the price
of a key, the longest span, the sampling rate, the commitment rule; :class:`ThesisParams`: the
persistence), which :class:`~stream.live.config.ProcessorConfig` holds as its ``selector``: the
parameters' type names the selector (their ``name``). A new selector is a class with ``Params``
(with a ``name``), ``labelled``, ``least_latency``, ``for_stream``, ``push`` and ``flush``
(:class:`SelectorKind`, :class:`LiveSelector`) registered here by that name; the processor does not
change.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton, body_height
from stream.live.candidates import CONFIRM, CandidateTracker, Verdict
from stream.live.keyer import COMMIT_RULES, Keyer, KeyerOutput
from stream.live.ring import FrameRing
from stream.live.segments import Closed, Segmenter

__all__ = [
    "LIVE_SELECTORS",
    "Decision",
    "ErrorParams",
    "ErrorSelector",
    "LatencyError",
    "LiveSelector",
    "SelectorKind",
    "SelectorParams",
    "ThesisParams",
    "params_of",
    "ThesisSelector",
    "key_price",
]

#: What a selector decides: a committed keyframe, or a candidate announced or retracted.
Decision = Closed | Verdict


class LatencyError(ValueError):
    """A ``--max-latency`` this stream's rate cannot keep; the message names the least it can."""


class LiveSelector(Protocol):
    """Turns frames into keyframes, causally and within the latency bound."""

    #: True: frames come once their cluster label and cosine score are known (one frame
    #: after they arrive); False: each frame as it arrives (its label may still be unknown, -1).
    labelled: bool

    def push(
        self, seq: NDArray, labels: NDArray, scores: NDArray, ring: FrameRing, last: bool = False
    ) -> list[Decision]:
        """Frames (n,) in seq order, with their labels and scores from ``ring`` (``last``: the
        stream's final frame). Returns what was decided, in order."""
        ...

    def flush(self, last_seq: int, ring: FrameRing) -> list[Decision]:
        """End of stream: the keyframes still open."""
        ...


@dataclass(frozen=True)
class ErrorParams:
    """The error selector's parameters. ``key_error``: the fraction of body height that prices a
    key (a key must save the squared error of one second of every joint off by that much);
    ``max_span``: the longest interval between two keys, in seconds (longer than any delay
    bound); ``key_rate``: how many frames per second the keyer sees, as candidate keys and as
    samples of the error (every fourth frame at 120 Hz, all at 30 Hz and below; its work falls
    with the square of that stride); ``commit_rule``: which path's first key is committed
    (:data:`~stream.live.keyer.COMMIT_RULES`: ``"open"``, the default, charges a path
    ``open_rate`` keys per second since its last key; ``"newest"`` is the earlier rule)."""

    name: ClassVar[str] = "error"  # the selector these are the parameters of
    key_error: float = 0.01
    max_span: float = 4.0
    key_rate: float = 30.0
    commit_rule: str = "open"
    open_rate: float = 1.0

    def __post_init__(self) -> None:
        if not (self.key_error > 0 and self.key_rate > 0 and self.max_span > 0 and self.open_rate >= 0):
            raise ValueError("key_error, key_rate and max_span must be positive and open_rate >= 0")
        if self.commit_rule not in COMMIT_RULES:
            raise ValueError(f"unknown commit rule {self.commit_rule!r}; expected one of {', '.join(COMMIT_RULES)}")

    def check(self, max_latency: float) -> None:
        """ValueError unless keys can be ``max_latency`` seconds late within a span."""
        if not self.max_span > max_latency:
            raise ValueError("max_span must be longer than max_latency")


@dataclass(frozen=True)
class ThesisParams:
    """The thesis selector's parameters. ``persist``: frames a cluster change must hold."""

    name: ClassVar[str] = "thesis"
    persist: int = 3

    def __post_init__(self) -> None:
        if self.persist < 1:
            raise ValueError("persist must be positive")

    def check(self, max_latency: float) -> None:
        pass


#: Any selector's parameters.
SelectorParams = ErrorParams | ThesisParams


class SelectorKind(Protocol):
    """What the registry holds for a selector (its class): its parameters' type, whether it takes
    labelled frames, the least delay bound it keeps, and how a stream's selector is made."""

    @property
    def Params(self) -> type[SelectorParams]: ...  # noqa: N802 (the class it names)

    @property
    def labelled(self) -> bool: ...

    def least_latency(self, params, fps: float, clusters: int) -> int:
        """The smallest delay bound, in frames, this selector keeps at ``fps`` with ``clusters``."""
        ...

    def lookback(self, params) -> int:
        """Frames older than the delay bound that a decision may still read from the ring."""
        ...

    def for_stream(
        self, skeleton: Skeleton, fps: float, params, latency_frames: int, first: NDArray, candidates: float | None
    ) -> LiveSelector:
        """The selector of one stream: ``first`` is its first frame's positions (J, 3),
        ``candidates`` the delay before a provisional key is announced, in seconds (None: none)."""
        ...


def key_price(n_joints: int, key_error: float, height: float, fps: float, stride: int = 1) -> float:
    """What one key costs the error selector, in squared file units: the squared error of one
    second (``fps / stride`` samples) of ``n_joints`` joints each off by ``key_error x height``."""
    return n_joints * (key_error * height) ** 2 * fps / stride


class ErrorSelector:
    """Keys of least reconstruction error (:class:`~stream.live.keyer.Keyer`) on the joints
    that are not end sites, sampled every ``stride``-th frame, fed as frames arrive."""

    Params = ErrorParams
    labelled = False

    def __init__(
        self,
        joints: NDArray,
        key_cost: float,
        commit: int,
        span: int,
        stride: int,
        open_charge: float = 0.0,
        rule: str = "open",
        candidates: tuple[int, int] | None = None,
    ) -> None:
        self.joints = joints  # (J',) the joints the error counts, as evaluated
        self.key_cost, self.commit, self.span, self.stride = key_cost, commit, span, stride
        self.open_charge, self.rule = open_charge, rule
        self.candidates = candidates  # (announce_after, tolerance) in frames, or None: no candidates
        self.keyer = self.new_keyer()
        self._last_key = -1
        self._pushed = -1  # the last sample handed to the keyer

    @classmethod
    def least_latency(cls, params: ErrorParams, fps: float, clusters: int) -> int:
        """A key is committed one frame after it at the earliest."""
        return 1

    @classmethod
    def lookback(cls, params: ErrorParams) -> int:
        return 0

    @classmethod
    def for_stream(
        cls,
        skeleton: Skeleton,
        fps: float,
        params: ErrorParams,
        latency_frames: int,
        first: NDArray,
        candidates: float | None = None,
    ) -> ErrorSelector:
        """Prices a key from the body height in the first frame (J, 3)."""
        joints = np.flatnonzero(~skeleton.end_site)
        height = body_height(skeleton, first[None].astype(np.float64), skeleton.offsets[None])
        # the keyer sees every stride-th frame (its candidates and the samples of its error, which
        # at 120 Hz is the same as every frame's to a few per cent), so a key is priced for those;
        # a bound shorter than the stride samples more densely, so that a key can be decided in time
        stride = min(max(int(round(fps / params.key_rate)), 1), latency_frames)
        if latency_frames < 4 * stride:  # a short bound: sample so that a key can wait the whole of it
            stride = max(s for s in range(1, stride + 1) if latency_frames % s == 0)
        # a key is committed at the sample that reaches its deadline, so at most latency_frames after it
        commit = (latency_frames // stride) * stride
        span = max(int(round(params.max_span * fps)), commit + 1)
        price = key_price(len(joints), params.key_error, height, fps, stride)
        # candidates: announced once on the chosen path for candidate_delay; a moving key is
        # followed for up to two samples per step
        follow = None if candidates is None else (min(int(candidates * fps + 1e-9), commit), 2 * stride)
        return cls(joints, price, commit, span, stride, params.open_rate * price / fps, params.commit_rule, follow)

    def new_keyer(self) -> Keyer:
        """A keyer with this selector's parameters, fed the sampled frames of :meth:`features`."""
        tracker = None if self.candidates is None else CandidateTracker(*self.candidates)
        return Keyer(3 * len(self.joints), self.key_cost, self.commit, self.span, self.open_charge, self.rule, tracker)

    def features(self, positions: NDArray) -> NDArray:
        """What the keyer sees of frames (n, J, 3): (n, 3 J') flattened joint positions."""
        return positions[:, self.joints].reshape(len(positions), -1)

    def sampled(self, seq: NDArray) -> NDArray:
        """The frames among ``seq`` the keyer takes."""
        return seq[seq % self.stride == 0]

    def push(
        self, seq: NDArray, labels: NDArray, scores: NDArray, ring: FrameRing, last: bool = False
    ) -> list[Decision]:
        if self._pushed < 0 and self._last_key < 0 and len(seq):
            self._last_key = int(seq[0]) - 1  # the first segment starts at the first frame (a restart's too)
        sampled = self.sampled(seq)
        if last and len(seq) and (not len(sampled) or sampled[-1] != seq[-1]):
            sampled = np.r_[sampled, seq[-1]]  # the last frame is a sample: the reconstruction ends there
        sampled = sampled[sampled > self._pushed]
        if not len(sampled):
            return []
        self._pushed = int(sampled[-1])
        return self._decisions(self.keyer.push(self.features(ring.positions[ring.slots(sampled)]), sampled), ring)

    def flush(self, last_seq: int, ring: FrameRing) -> list[Decision]:
        return self._decisions(self.keyer.flush(), ring)

    def _decisions(self, out: KeyerOutput, ring: FrameRing) -> list[Decision]:
        if self.candidates is None:
            return [self._closed(key, decided, ring) for key, decided in out.keys]
        decisions: list[Decision] = []
        for v in out.verdicts:  # a confirm is its committed key, in the order they were reached
            decisions.append(self._closed(v.seq, v.at, ring, v) if v.kind == CONFIRM else v)
        return decisions

    def _closed(self, key: int, decided: int, ring: FrameRing, confirm: Verdict | None = None) -> Closed:
        slot = ring.slot(key)
        c = Closed(key, float(ring.score[slot]), int(ring.label[slot]), self._last_key + 1, key, decided)
        self._last_key = key
        return c if confirm is None else replace(c, candidate=confirm.id, moved=confirm.moved)


class ThesisSelector:
    """The lowest-score frame of each run of one cluster (:class:`~stream.live.segments.Segmenter`).

    Its open segment's best frame changes with every frame, so it announces no provisional
    keys: with candidates on, each key is announced and confirmed as it is committed."""

    Params = ThesisParams
    labelled = True

    def __init__(self, persist: int, latency_frames: int, candidates: bool = False) -> None:
        self.segmenter = Segmenter(persist, latency_frames)
        self.latency_frames = latency_frames
        self.tracker = CandidateTracker(0, 0) if candidates else None

    @classmethod
    def least_latency(cls, params: ThesisParams, fps: float, clusters: int) -> int:
        """The label change must persist, and the first model be fitted in time."""
        return max(params.persist + 1, max(clusters, 2) - 1)

    @classmethod
    def lookback(cls, params: ThesisParams) -> int:
        return params.persist

    @classmethod
    def for_stream(
        cls,
        skeleton: Skeleton,
        fps: float,
        params: ThesisParams,
        latency_frames: int,
        first: NDArray,
        candidates: float | None = None,
    ) -> ThesisSelector:
        return cls(params.persist, latency_frames, candidates is not None)

    def push(
        self, seq: NDArray, labels: NDArray, scores: NDArray, ring: FrameRing, last: bool = False
    ) -> list[Decision]:
        # the segmenter decides on frame f once its score is known, that is when f + 1 arrives (the
        # stream's last frame, whose score stays unknown, at the end of the stream)
        return self._decisions(self.segmenter.push(seq, labels, scores), 0 if last else 1)

    def flush(self, last_seq: int, ring: FrameRing) -> list[Decision]:
        return self._decisions(self.segmenter.flush(last_seq), 0)

    def _decisions(self, closed: list[Closed], after: int) -> list[Decision]:
        out: list[Decision] = []
        for c in closed:
            c = replace(c, decided=c.decided + after)
            if self.tracker is None:
                out.append(c)
                continue
            candidate, confirm = self.tracker.step(c.decided, [], [c.seq], self.latency_frames)
            out += [candidate, replace(c, candidate=confirm.id, moved=confirm.moved)]
        return out


#: The live selectors by name (their parameters' ``name``: ``ProcessorConfig.selector.name``).
LIVE_SELECTORS: dict[str, SelectorKind] = {"error": ErrorSelector, "thesis": ThesisSelector}


def params_of(name: str) -> SelectorParams:
    """The default parameters of the selector called ``name``, which name it in a config."""
    if name not in LIVE_SELECTORS:
        raise ValueError(f"unknown selector {name!r}; expected one of {', '.join(LIVE_SELECTORS)}")
    return LIVE_SELECTORS[name].Params()
