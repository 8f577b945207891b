"""Causal keyframe candidates: temporal segments of one cluster, lowest score wins.

Frames arrive in sequence order with a cluster label and a score (the
cosine turn; lower means the motion turns more). They fall into segments of
one cluster. A label change counts only once the new label has held for
``persist`` frames; a shorter run of other labels stays in the current
segment. When a segment closes, or when it has lasted ``max_latency``
frames, its frame with the lowest score is the keyframe (the earliest of
ties; a segment whose scores are all unknown gives its first frame), and a
new segment begins.

Work is per run of equal labels (a loop over runs, each handled with
vectorised numpy), not per frame. The result does not depend on how frames
are batched.

A decision made while handling frame ``f`` is reported with ``decided =
f``; the score of ``f`` needs frame ``f + 1``, so a keyframe's latency in
frames is ``decided + 1 - seq``, at most ``max_latency``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Closed", "Segmenter"]


@dataclass(frozen=True)
class Closed:
    """A segment's keyframe: its ``seq``, ``score``, the segment's ``cluster``
    and first and last ``seq``, and the ``seq`` whose handling decided it; with
    candidates on, the ``candidate`` it confirms and how far it ``moved`` (frames)."""

    seq: int
    score: float
    cluster: int
    start: int
    end: int
    decided: int
    candidate: int | None = None
    moved: int = 0


class _Span:
    """Frames of one label so far: first and last seq, and the best frame."""

    __slots__ = ("label", "start", "end", "count", "best_seq", "best_score")

    def __init__(self, label: int, start: int) -> None:
        self.label = label
        self.start = start  # first seq it covers (its deadline counts from here)
        self.end = start - 1  # last seq it holds
        self.count = 0  # frames it holds (fewer than end - start + 1 when frames were lost)
        self.best_seq = -1
        self.best_score = np.inf

    def add(self, seq: NDArray, score: NDArray) -> None:
        """Append frames (seq ascending); keep the lowest score, the earliest of ties."""
        if not len(seq):
            return
        s = np.where(np.isnan(score), np.inf, score)
        i = int(np.argmin(s))
        if self.best_seq < 0 or s[i] < self.best_score:
            self.best_seq, self.best_score = int(seq[i]), float(s[i])
        self.end = int(seq[-1])
        self.count += len(seq)

    def merge(self, other: _Span) -> None:
        """Take in the frames of a later span."""
        if other.best_seq >= 0 and (self.best_seq < 0 or other.best_score < self.best_score):
            self.best_seq, self.best_score = other.best_seq, other.best_score
        self.start = min(self.start, other.start)
        self.end = max(self.end, other.end)
        self.count += other.count


class Segmenter:
    """Turns (seq, label, score) streams into :class:`Closed` keyframes."""

    def __init__(self, persist: int = 3, max_latency: int = 120) -> None:
        if persist < 1 or max_latency <= persist:
            raise ValueError("persist must be >= 1 and max_latency > persist frames")
        self.persist = persist
        self.max_latency = max_latency
        self._seg: _Span | None = None  # the open segment
        self._cand: _Span | None = None  # a run of another label, not yet long enough to count

    def _close(self, decided: int, out: list[Closed]) -> None:
        seg = self._seg
        if seg is None or seg.count == 0:
            return
        score = seg.best_score if np.isfinite(seg.best_score) else float("nan")
        out.append(Closed(seg.best_seq, score, seg.label, seg.start, seg.end, decided))

    def _add(self, seq: NDArray, score: NDArray, out: list[Closed]) -> None:
        """Add frames of the open segment's label, closing it whenever it reaches ``max_latency``."""
        while len(seq):
            seg = self._seg
            assert seg is not None  # frames are added to the open segment
            deadline = seg.start + self.max_latency - 1
            cut = int(np.searchsorted(seq, deadline, side="right"))
            seg.add(seq[:cut], score[:cut])
            if cut == len(seq) and seq[-1] < deadline:
                return
            # decided at the deadline frame, or at the first frame past it when a gap skipped it
            decided = deadline if cut and seq[cut - 1] == deadline else int(seq[min(cut, len(seq) - 1)])
            self._close(decided, out)
            self._seg = _Span(seg.label, deadline + 1)
            seq, score = seq[cut:], score[cut:]

    def _candidate(self, s: NDArray, sc: NDArray, out: list[Closed]) -> None:
        """Frames of another label than the open segment's, continuing the pending run."""
        assert self._cand is not None  # a run of another label than the open segment's
        label = self._cand.label
        while len(s):
            cand, seg = self._cand, self._seg
            assert cand is not None and seg is not None
            need = self.persist - cand.count  # frames still needed to confirm the change
            confirm = need - 1 if need <= len(s) else len(s)  # index of the confirming frame
            late = np.flatnonzero(s >= seg.start + self.max_latency - 1)
            if len(late) and late[0] < confirm:
                # the open segment's deadline comes first: the run so far stays in it, and it is decided
                i = int(late[0])
                cand.add(s[: i + 1], sc[: i + 1])
                seg.merge(cand)
                self._close(int(s[i]), out)
                self._seg = _Span(seg.label, int(s[i]) + 1)
                s, sc = s[i + 1 :], sc[i + 1 :]
                self._cand = _Span(label, int(s[0])) if len(s) else None
                continue
            if confirm == len(s):  # not yet long enough
                cand.add(s, sc)
                return
            cand.add(s[:need], sc[:need])
            decided = int(s[need - 1])
            self._close(decided, out)
            self._seg, self._cand = cand, None
            if decided >= cand.start + self.max_latency - 1:  # a gap took the new segment past its deadline
                self._close(decided, out)
                self._seg = _Span(label, decided + 1)
            self._add(s[need:], sc[need:], out)
            return

    def push(self, seq: NDArray, labels: NDArray, scores: NDArray) -> list[Closed]:
        """Frames in seq order (gaps allowed): seq (n,), labels (n,), scores (n,)."""
        out: list[Closed] = []
        seq = np.asarray(seq, dtype=np.int64)
        labels = np.asarray(labels)
        scores = np.asarray(scores, dtype=np.float64)
        if not len(seq):
            return out
        bounds = (np.flatnonzero(labels[1:] != labels[:-1]) + 1).tolist()
        for a, b in zip([0] + bounds, bounds + [len(seq)]):  # one step per run of equal labels
            label = int(labels[a])
            s, sc = seq[a:b], scores[a:b]
            if self._seg is None:
                self._seg = _Span(label, int(s[0]))
            if label == self._seg.label:
                if self._cand is not None:  # a run too short to count stays in the segment
                    self._seg.merge(self._cand)
                    self._cand = None
                self._add(s, sc, out)
                continue
            if self._cand is not None and self._cand.label != label:
                self._seg.merge(self._cand)
                self._cand = None
            if self._cand is None:
                self._cand = _Span(label, int(s[0]))
            self._candidate(s, sc, out)
        return out

    def flush(self, last_seq: int) -> list[Closed]:
        """End of stream: close what is open (a pending run joins the segment)."""
        out: list[Closed] = []
        if self._seg is not None:
            if self._cand is not None:
                self._seg.merge(self._cand)
            self._close(last_seq, out)
        self._seg = self._cand = None
        return out
