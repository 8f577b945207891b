"""Which labelled frames become keyframes: the live selectors, behind one protocol.

The processor labels and scores every frame (cluster, cosine turn) and hands
the frames whose score is known to its :class:`LiveSelector`, which returns
the keyframes it has decided as :class:`~stream.live.segments.Closed` values.
Two are registered in :data:`LIVE_SELECTORS`:

- ``"error"`` (:class:`ErrorSelector`, the default): the
  :class:`~stream.live.keyer.Keyer` on the joint positions, the keys of
  least linear-reconstruction error for their number, each key costing
  ``key_error`` (a fraction of body height): a key must save the squared
  error of one second of every joint off by that much. Measured on the
  shared data (``make eval``), its error is within a few per cent of the
  exact optimum with as many keys.
- ``"thesis"`` (:class:`ThesisSelector`): the thesis' rule made causal: the
  :class:`~stream.live.segments.Segmenter` cuts the stream into runs of one
  cluster, and each run's frame with the lowest cosine score is its key.

A new selector is a class with ``push`` and ``flush`` and a factory
registered here by name; the processor does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton, body_height
from stream.live.keyer import Keyer
from stream.live.ring import FrameRing
from stream.live.segments import Closed, Segmenter

if TYPE_CHECKING:
    from stream.live.config import ProcessorConfig

__all__ = ["LIVE_SELECTORS", "KEYER_RUNS_PER_SECOND", "ErrorSelector", "LiveSelector", "ThesisSelector", "key_price"]

#: How often the keyer's recursion runs: its fixed cost per run (about 0.2 ms of numpy calls)
#: is shared by a fifth of a second of frames, and a key waits at most that much longer.
KEYER_RUNS_PER_SECOND = 5.0


class LiveSelector(Protocol):
    """Turns labelled, scored frames into keyframes, causally and within the latency bound."""

    def push(self, seq: NDArray, labels: NDArray, scores: NDArray, ring: FrameRing, last: bool = False) -> list[Closed]:
        """Frames (n,) in seq order whose label and score are known (``last``: the stream's
        final frame, whose score is unknown). Returns the keyframes decided."""
        ...

    def flush(self, last_seq: int, ring: FrameRing) -> list[Closed]:
        """End of stream: the keyframes still open."""
        ...


#: (skeleton, fps, config, max latency in frames, the first frame's positions (J, 3)) -> a selector
SelectorFactory = Callable[[Skeleton, float, "ProcessorConfig", int, NDArray], LiveSelector]


def key_price(n_joints: int, key_error: float, height: float, fps: float, stride: int = 1) -> float:
    """What one key costs the error selector, in squared file units: the squared error of one
    second (``fps / stride`` samples) of ``n_joints`` joints each off by ``key_error x height``."""
    return n_joints * (key_error * height) ** 2 * fps / stride


class ErrorSelector:
    """Keys of least reconstruction error (:class:`~stream.live.keyer.Keyer`) on the joints
    that are not end sites, sampled every ``stride``-th frame."""

    def __init__(self, joints: NDArray, key_cost: float, commit: int, span: int, stride: int, group: int) -> None:
        self.joints = joints  # (J',) the joints the error counts, as evaluated
        self.key_cost, self.commit, self.span, self.stride, self.group = key_cost, commit, span, stride, group
        self.keyer = self.new_keyer()
        self._last_key = -1

    @classmethod
    def for_stream(
        cls, skeleton: Skeleton, fps: float, config: ProcessorConfig, latency_frames: int, first: NDArray
    ) -> ErrorSelector:
        """Prices a key from the body height in the first frame (J, 3)."""
        joints = np.flatnonzero(~skeleton.end_site)
        height = body_height(skeleton, first[None].astype(np.float64), skeleton.offsets[None])
        # the keyer sees every stride-th frame (its candidates and the samples of its error, which
        # at 120 Hz is the same as every frame's to a few per cent), so a key is priced for those
        stride = max(int(round(fps / config.key_rate)), 1)
        group = max(int(round(fps / KEYER_RUNS_PER_SECOND)), 1)
        # committed at a candidate (up to stride - 1 late), emitted with the next group (up to group later)
        commit = max(latency_frames - stride - group, 1)
        span = max(int(round(config.max_span * fps)), commit + 1)
        return cls(joints, key_price(len(joints), config.key_error, height, fps, stride), commit, span, stride, group)

    def new_keyer(self) -> Keyer:
        """A keyer with this selector's parameters, fed the sampled frames of :meth:`features`."""
        return Keyer(3 * len(self.joints), self.key_cost, self.commit, self.span, 1, self.group)

    def features(self, positions: NDArray) -> NDArray:
        """What the keyer sees of frames (n, J, 3): (n, 3 J') flattened joint positions."""
        return positions[:, self.joints].reshape(len(positions), -1)

    def sampled(self, seq: NDArray) -> NDArray:
        """The frames among ``seq`` the keyer takes."""
        return seq[seq % self.stride == 0]

    def push(self, seq: NDArray, labels: NDArray, scores: NDArray, ring: FrameRing, last: bool = False) -> list[Closed]:
        if not last:
            seq = self.sampled(seq)
        if not len(seq):
            return []
        return self._closed(self.keyer.push(self.features(ring.positions[ring.slots(seq)]), seq), ring)

    def flush(self, last_seq: int, ring: FrameRing) -> list[Closed]:
        return self._closed(self.keyer.flush(), ring)

    def _closed(self, keys: list[tuple[int, int]], ring: FrameRing) -> list[Closed]:
        out = []
        for key, decided in keys:
            slot = key % ring.size
            out.append(Closed(key, float(ring.score[slot]), int(ring.label[slot]), self._last_key + 1, key, decided))
            self._last_key = key
        return out


class ThesisSelector:
    """The lowest-score frame of each run of one cluster (:class:`~stream.live.segments.Segmenter`)."""

    def __init__(self, persist: int, latency_frames: int) -> None:
        self.segmenter = Segmenter(persist, latency_frames)

    @classmethod
    def for_stream(
        cls, skeleton: Skeleton, fps: float, config: ProcessorConfig, latency_frames: int, first: NDArray
    ) -> ThesisSelector:
        return cls(config.persist, latency_frames)

    def push(self, seq: NDArray, labels: NDArray, scores: NDArray, ring: FrameRing, last: bool = False) -> list[Closed]:
        return self.segmenter.push(seq, labels, scores)

    def flush(self, last_seq: int, ring: FrameRing) -> list[Closed]:
        return self.segmenter.flush(last_seq)


#: The live selectors by name (``ProcessorConfig.selector``).
LIVE_SELECTORS: dict[str, SelectorFactory] = {
    "error": ErrorSelector.for_stream,
    "thesis": ThesisSelector.for_stream,
}
