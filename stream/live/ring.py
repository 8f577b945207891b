"""The recent frames of one stream, found by sequence number: what a pending keyframe's event needs."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["FrameRing"]


class FrameRing:
    """The last ``size`` frames that arrived, in slots by arrival (the ``i``-th frame put is in slot
    ``i % size``), found by their sequence number: :meth:`slots`. By arrival, not by ``seq``, so
    that a lost stretch of frames does not make a new frame take the slot of a pending keyframe
    from before it (the frames a key waits for are counted in arrivals).

    ``positions`` (size, J, 3) float32 in file units as they arrived;
    ``rotations`` (size, J, 4) float32 local unit quaternions (x, y, z, w) when
    the stream carries them (``rotations=True``), else None; ``arrival`` (size,)
    clock seconds; ``seq`` (size,) the frame in each slot (-1: none yet);
    ``label`` (size,) its cluster and ``score`` (size,) its cosine turn, once
    known (-1 and NaN: not yet).
    """

    def __init__(self, size: int, n_joints: int, rotations: bool = False) -> None:
        self.size = size
        self.positions = np.zeros((size, n_joints, 3), dtype=np.float32)
        self.rotations = np.zeros((size, n_joints, 4), dtype=np.float32) if rotations else None
        self.arrival = np.zeros(size)
        self.seq = np.full(size, -1, dtype=np.int64)
        self.label = np.full(size, -1, dtype=np.intp)
        self.score = np.full(size, np.nan)
        self._put = 0  # frames put so far
        # the runs of consecutive seqs among the held frames: each one's first seq and its arrival
        # index (one run while no frame is lost: a slot is then (seq + _run_put - _run_seq) % size)
        self._run_seq = np.zeros(0, dtype=np.int64)
        self._run_put = np.zeros(0, dtype=np.int64)

    @staticmethod
    def bytes_for(size: int, n_joints: int, rotations: bool = False) -> int:
        """What a ring of ``size`` frames of ``n_joints`` holds in its position (and rotation) buffers."""
        return (28 if rotations else 12) * n_joints * size

    def slots(self, seq: NDArray) -> NDArray:
        """The slots of frames ``seq`` (n,); a frame the ring does not hold (lost, or put too long
        ago) gets a slot whose ``seq`` is another (:meth:`holds`)."""
        seq = np.asarray(seq, dtype=np.int64)
        if len(self._run_seq) <= 1:
            first_seq, first_put = (self._run_seq[0], self._run_put[0]) if len(self._run_seq) else (0, 0)
            return (seq - first_seq + first_put) % self.size
        k = np.maximum(np.searchsorted(self._run_seq, seq, side="right") - 1, 0)
        return (seq - self._run_seq[k] + self._run_put[k]) % self.size

    def slot(self, seq: int) -> int:
        return int(self.slots(np.array([seq]))[0])

    def put(self, seq: NDArray, positions: NDArray, arrival: NDArray, rotations: NDArray | None = None) -> None:
        """Frames (n,) in increasing seq, with positions (n, J, 3), arrival times (n,) and, in a ring
        that keeps them, rotations (n, J, 4)."""
        n = len(seq)
        if n == 0:
            return
        seq = np.asarray(seq, dtype=np.int64)
        held = self.seq[(self._put - 1) % self.size] if self._put else -2
        previous = np.empty_like(seq)  # each frame's predecessor put (np.diff's prepend costs twice this)
        previous[0], previous[1:] = held, seq[:-1]
        starts = (seq - previous != 1).nonzero()[0]  # a new run after each lost stretch (flatnonzero: 2x)
        if len(starts):
            self._run_seq = np.r_[self._run_seq, seq[starts]]
            self._run_put = np.r_[self._run_put, self._put + starts]
            # runs wholly overwritten: every frame of theirs was put more than size frames ago
            gone = int(np.searchsorted(self._run_put, self._put + n - self.size, side="right")) - 1
            if gone > 0:
                self._run_seq, self._run_put = self._run_seq[gone:], self._run_put[gone:]
        start = self._put % self.size
        # a slice while the frames do not wrap round the ring (all but one put in size / n): a third
        # of the time of an index array
        slot = slice(start, start + n) if start + n <= self.size else (start + np.arange(n)) % self.size
        self._put += n
        self.positions[slot] = positions
        if self.rotations is not None and rotations is not None:
            self.rotations[slot] = rotations
        self.arrival[slot] = arrival
        self.seq[slot] = seq
        self.label[slot], self.score[slot] = -1, np.nan

    def mark(self, seq: NDArray, labels: NDArray, scores: NDArray) -> None:
        """Frames' cluster labels and scores, once known."""
        slot = self.slots(seq)
        self.label[slot], self.score[slot] = labels, scores

    def holds(self, seq: int) -> bool:
        return bool(self.seq[self.slot(seq)] == seq)

    @property
    def nbytes(self) -> int:
        arrays = (self.positions, self.rotations, self.arrival, self.seq, self.label, self.score)
        return sum(a.nbytes for a in arrays if a is not None)
