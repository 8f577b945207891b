"""What the monitor gathers from one drain of the sockets before it processes it: each stream's
frames (:class:`Batch`), and how a problem line names frames (:class:`Which`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

__all__ = ["Batch", "Which"]


class Which(NamedTuple):
    """Frames a problem line names: ``frame 5``, or ``frames 5-68`` of a batch."""

    seq: int
    n: int

    def __str__(self) -> str:
        return f"frame {self.seq}" if self.n == 1 else f"frames {self.seq}-{self.seq + self.n - 1}"


@dataclass
class Batch:
    """Frames of one stream gathered from one drain of the sockets: single frames as they come, and
    blocks (a batched message's frames, or the single frames before it) as arrays."""

    positions: list = field(default_factory=list)
    seq: list = field(default_factory=list)
    arrival: list = field(default_factory=list)
    rotations: list = field(default_factory=list)
    blocks: list = field(default_factory=list)  # (positions (n, J, 3), seq (n,), arrival (n,), rotations)
    n: int = 0

    def one(self, positions, seq: int, arrival: float, rotations) -> None:
        self.positions.append(positions)
        self.seq.append(seq)
        self.arrival.append(arrival)
        self.rotations.append(rotations)
        self.n += 1

    def block(self, positions, seq, arrival, rotations) -> None:
        self._close()
        self.blocks.append((positions, seq, arrival, rotations))
        self.n += len(seq)

    def _close(self) -> None:
        if self.seq:
            q = None if self.rotations[0] is None else np.stack(self.rotations)
            self.blocks.append((np.stack(self.positions), np.array(self.seq), np.array(self.arrival), q))
            self.positions, self.seq, self.arrival, self.rotations = [], [], [], []

    def arrays(self):
        """(positions (n, J, 3), seq (n,), arrival (n,), rotations (n, J, 4) or None) in arrival
        order (a stream's frames all carry rotations, or none do)."""
        self._close()
        if len(self.blocks) == 1:
            return self.blocks[0]
        p, seq, arrival, q = zip(*self.blocks)
        return (
            np.concatenate(p),
            np.concatenate(seq),
            np.concatenate(arrival),
            None if q[0] is None else np.concatenate(q),
        )
