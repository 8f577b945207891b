"""The candidate tracker against its specification: :class:`Plain` below is the tracker as first
written (each rule a direct filter or search over every pending candidate), and the tracker, which
keeps its pending candidates in seq order and takes its retractions as a prefix, must give the same
verdicts, counts and pending candidates after every step of any sequence of samples."""

from __future__ import annotations

from conftest import HYPOTHESIS
from hypothesis import given, settings
from hypothesis import strategies as st

from stream.live.candidates import CANDIDATE, CONFIRM, RETRACT, CandidateTracker, Verdict


class Plain:
    """The specification: the tracker's rules written as plainly as they read."""

    def __init__(self, announce_after: int, tolerance: int) -> None:
        self.announce_after, self.tolerance = announce_after, tolerance
        self.pending: list[list[int]] = []  # [id, announced, seq]
        self.next_id = self.announced = self.confirmed = self.retracted = 0

    def _announce(self, seq: int, at: int, out: list[Verdict]) -> list[int]:
        c = [self.next_id, seq, seq]
        self.next_id += 1
        self.announced += 1
        out.append(Verdict(CANDIDATE, c[0], seq, at))
        return c

    def _retract(self, gone, at: int, out: list[Verdict]) -> None:
        for c in [c for c in self.pending if gone(c)]:
            self.retracted += 1
            out.append(Verdict(RETRACT, c[0], c[2], at))
        self.pending = [c for c in self.pending if not gone(c)]

    def _confirm(self, key: int, at: int, out: list[Verdict]) -> None:
        near = [c for c in self.pending if abs(c[2] - key) <= self.tolerance]
        if near:
            c = min(near, key=lambda c: (abs(c[2] - key), c[2]))
            self.pending.remove(c)
        else:
            c = self._announce(key, at, out)
        self.confirmed += 1
        out.append(Verdict(CONFIRM, c[0], key, at, key - c[1]))
        self._retract(lambda p: p[2] <= key, at, out)

    def step(self, at: int, provisional: list[int], committed: list[int], commit_after: int) -> list[Verdict]:
        out: list[Verdict] = []
        for key in committed:
            self._confirm(key, at, out)
        taken: set[int] = set()
        for c in self.pending:
            best = None
            for p in provisional:
                d = abs(p - c[2])
                if d <= self.tolerance and p not in taken and (best is None or d < abs(best - c[2])):
                    best = p
            if best is not None:
                c[2] = best
                taken.add(best)
        for p in provisional:
            if p not in taken and at - p >= self.announce_after:
                self.pending.append(self._announce(p, at, out))
        self.pending.sort(key=lambda c: c[2])
        self._retract(lambda c: at - c[2] >= commit_after, at, out)
        return out

    def finish(self, at: int, keys: list[int]) -> list[Verdict]:
        out: list[Verdict] = []
        for key in keys:
            self._confirm(key, at, out)
        self._retract(lambda c: True, at, out)
        return out


def state(t) -> tuple:
    pending = [[c.id, c.announced, c.seq] for c in t._pending] if isinstance(t, CandidateTracker) else t.pending
    return pending, t.announced, t.confirmed, t.retracted


def _keys(draw, low: int, high: int, near: list[int]) -> list[int]:
    """Up to two increasing keys in [low, high], most often a few frames from one in ``near`` (where
    the pending candidates are, so that ties and near misses come up)."""
    if low > high:
        return []
    around = [k for p in near for k in range(p - 3, p + 4) if low <= k <= high]
    pool = st.sampled_from(around) if around and draw(st.booleans()) else st.integers(low, high)
    return sorted(draw(st.sets(pool, max_size=2)))


@st.composite
def samples(draw):
    """A stream's samples: for each, its seq (increasing), the keys committed at it (increasing,
    behind it) and the provisional keys after them (increasing, around it); then the keys the end
    commits."""
    steps, at, last_key, provisional = [], 0, -1, []
    for _ in range(draw(st.integers(1, 40))):
        at += draw(st.integers(1, 6))
        committed = _keys(draw, last_key + 1, at, provisional)
        last_key = committed[-1] if committed else last_key
        provisional = sorted(draw(st.sets(st.integers(max(last_key + 1, at - 12), at + 8), max_size=7)))
        steps.append((at, provisional, committed))
    return steps, _keys(draw, last_key + 1, at, provisional)


@settings(max_examples=300, **HYPOTHESIS)
@given(samples(), st.integers(0, 12), st.integers(0, 10), st.integers(1, 40))
def test_the_tracker_gives_the_verdicts_of_its_plain_specification(stream, announce_after, tolerance, commit_after):
    steps, final = stream
    tracker, plain = CandidateTracker(announce_after, tolerance), Plain(announce_after, tolerance)
    for at, provisional, committed in steps:
        verdicts = tracker.step(at, provisional, committed, commit_after)
        assert verdicts == plain.step(at, provisional, committed, commit_after)
        assert state(tracker) == state(plain)
    at = steps[-1][0]
    assert tracker.finish(at, final) == plain.finish(at, final) and state(tracker) == state(plain)
    assert not tracker._pending and tracker.announced == tracker.confirmed + tracker.retracted
