"""Provisional keyframes and their verdicts: candidate, then confirm or retract. Pure Python, no clock.

A live selector knows where it expects keys long before it may commit one (the error
selector's chosen path names them; the thesis rule's open segment has a best frame so far).
:class:`CandidateTracker` follows those *provisional* keys sample by sample and turns them
into :class:`Verdict` values:

- ``candidate``: a provisional key that has been on the selector's path for at least
  ``announce_after`` frames is announced, with an id unique within the stream (0, 1, 2, ...);
- a candidate follows its provisional key while it moves by at most ``tolerance`` frames
  per step (a key further away is a new candidate);
- ``confirm``: the selector committed a key; the pending candidate nearest to it (within
  ``tolerance``) is confirmed, with how far it moved since it was announced. A committed
  key no candidate stands for is announced and confirmed at once, so every committed key
  was a candidate first;
- ``retract``: a candidate that can no longer become a key: the committed key passed it, or
  its frame is older than the delay bound and it was not committed.

Everything is decided per sample in sequence order, so the verdicts do not depend on how
frames were batched.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter

__all__ = ["CANDIDATE", "CONFIRM", "RETRACT", "CandidateTracker", "Verdict"]

CANDIDATE, CONFIRM, RETRACT = "candidate", "confirm", "retract"


@dataclass(frozen=True, slots=True)
class Verdict:
    """``kind`` (candidate, confirm or retract), the candidate's ``id``, its frame ``seq`` (where
    it was announced, committed or last stood), ``at`` the sample whose arrival reached the
    verdict, and for a confirm how far the key ``moved`` from where it was announced (frames)."""

    kind: str
    id: int
    seq: int
    at: int
    moved: int = 0


class _Pending:
    __slots__ = ("id", "announced", "seq")

    def __init__(self, id: int, announced: int) -> None:
        self.id, self.announced, self.seq = id, announced, announced


_seq = attrgetter("seq")


class CandidateTracker:
    """Candidates of one stream. ``announce_after`` and ``tolerance`` in frames (>= 0)."""

    def __init__(self, announce_after: int, tolerance: int) -> None:
        if announce_after < 0 or tolerance < 0:
            raise ValueError("announce_after and tolerance must be >= 0 frames")
        self.announce_after, self.tolerance = int(announce_after), int(tolerance)
        self._pending: list[_Pending] = []  # in increasing seq
        self._next_id = 0
        self.announced = self.confirmed = self.retracted = 0

    def _announce(self, seq: int, at: int, out: list[Verdict]) -> _Pending:
        c = _Pending(self._next_id, seq)
        self._next_id += 1
        self.announced += 1
        out.append(Verdict(CANDIDATE, c.id, seq, at))
        return c

    def _confirm(self, key: int, at: int, out: list[Verdict]) -> None:
        tolerance, best, gap = self.tolerance, None, 0
        for c in self._pending:  # the nearest, the earlier of two as near
            d = c.seq - key if c.seq >= key else key - c.seq
            if d <= tolerance and (best is None or d < gap):
                best, gap = c, d
        if best is not None:
            self._pending.remove(best)
        else:
            best = self._announce(key, at, out)
        self.confirmed += 1
        out.append(Verdict(CONFIRM, best.id, key, at, key - best.announced))
        self._retract_upto(key, at, out)  # passed by the committed key

    def _retract_upto(self, seq: int, at: int, out: list[Verdict]) -> None:
        """Retract the pending candidates at ``seq`` or before: a prefix, as they are in seq order."""
        pending = self._pending
        n = 0
        while n < len(pending) and pending[n].seq <= seq:
            c = pending[n]
            out.append(Verdict(RETRACT, c.id, c.seq, at))
            n += 1
        if n:
            self.retracted += n
            del pending[:n]

    def step(self, at: int, provisional: list[int], committed: list[int], commit_after: int) -> list[Verdict]:
        """After sample ``at``: the keys committed at it and the provisional keys still
        expected after them (increasing seq); ``commit_after`` the delay bound in frames."""
        out: list[Verdict] = []
        for key in committed:
            self._confirm(key, at, out)
        pending, tolerance = self._pending, self.tolerance
        # pending candidates follow the provisional keys (nearest first, each key once)
        taken: set[int] = set()
        if provisional:
            for c in pending:
                seq, best, gap = c.seq, None, 0
                for p in provisional:
                    d = p - seq if p >= seq else seq - p
                    if d <= tolerance and (best is None or d < gap) and p not in taken:
                        best, gap = p, d
                if best is not None:
                    c.seq = best
                    taken.add(best)
            for p in provisional:
                if at - p >= self.announce_after and p not in taken:
                    pending.append(self._announce(p, at, out))
            pending.sort(key=_seq)
        self._retract_upto(at - commit_after, at, out)  # past the bound, not committed
        return out

    def finish(self, at: int, keys: list[int]) -> list[Verdict]:
        """End of stream: ``keys`` are committed at ``at``; every other candidate is retracted."""
        out: list[Verdict] = []
        for key in keys:
            self._confirm(key, at, out)
        self.retracted += len(self._pending)
        out += [Verdict(RETRACT, c.id, c.seq, at) for c in self._pending]
        self._pending = []
        return out
