"""The recent frames of one stream, by sequence number: what a pending keyframe's event needs."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["FrameRing"]


class FrameRing:
    """The last ``size`` frames: frame ``seq`` lives in slot ``seq % size``.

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

    @staticmethod
    def bytes_for(size: int, n_joints: int, rotations: bool = False) -> int:
        """What a ring of ``size`` frames of ``n_joints`` holds in its position (and rotation) buffers."""
        return (28 if rotations else 12) * n_joints * size

    def slots(self, seq: NDArray) -> NDArray:
        return seq % self.size

    def put(self, seq: NDArray, positions: NDArray, arrival: NDArray, rotations: NDArray | None = None) -> None:
        """Frames (n,) with positions (n, J, 3), arrival times (n,) and, in a ring that keeps them,
        rotations (n, J, 4)."""
        slot = seq % self.size
        self.positions[slot] = positions
        if self.rotations is not None and rotations is not None:
            self.rotations[slot] = rotations
        self.arrival[slot] = arrival
        self.seq[slot] = seq
        self.label[slot], self.score[slot] = -1, np.nan

    def mark(self, seq: NDArray, labels: NDArray, scores: NDArray) -> None:
        """Frames' cluster labels and scores, once known."""
        slot = seq % self.size
        self.label[slot], self.score[slot] = labels, scores

    def holds(self, seq: int) -> bool:
        return bool(self.seq[seq % self.size] == seq)

    @property
    def nbytes(self) -> int:
        arrays = (self.positions, self.rotations, self.arrival, self.seq, self.label, self.score)
        return sum(a.nbytes for a in arrays if a is not None)
