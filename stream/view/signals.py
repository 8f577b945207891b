"""The selection plot's signal: what the live selector picks its keys by, frame by frame. Pure numpy.

The thesis rule picks, per cluster run, the frame whose neighbouring PCA difference vectors turn the
most: its signal is that cosine score, known one frame after its frame (the processor sends it). The
error selector keeps the keys whose linear interpolation rebuilds the joints with the least squared
error, a key costing as much as one second of every joint off by ``key_error`` of the body height: its
signal is each frame's reconstruction error by the keys committed so far (:class:`KeyedError`), known
once the key after the frame is committed, and the price as that one second's error (the level at which
a second of motion is worth a key).

Positions are (n, J, 3) in file units; errors the root mean square over the joints the selector counts
(those that are not end sites), in file units (the sink shows centimetres).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["SIGNALS", "KeyedError", "Signal"]


class Signal(NamedTuple):
    """How the selection plot shows a selector's signal: the series it draws (``<s>/series/<entity>``)
    and the plot's title."""

    entity: str
    title: str


#: The selection plot for each live selector (stream.live.selector.LIVE_SELECTORS).
SIGNALS = {
    "error": Signal("error", "selection: reconstruction error by the committed keys and the key price, cm"),
    "thesis": Signal("score", "selection: cosine score, keys (dots) and candidates (crosses)"),
}


class KeyedError:
    """Each frame's reconstruction error by the committed keys: the RMS distance of ``joints`` from the pose
    interpolated linearly between the keys before and after it (held before the first key). Frames and keys
    come in any order (the first keys may be committed before their frames reach the view); a frame's error
    is given once a key at or after it is known, and the frame is then let go, so what is held is bounded by
    the longest span between keys and the delay bound."""

    def __init__(self, joints: NDArray) -> None:
        self.joints = np.asarray(joints, dtype=np.intp)  # (J',) the joints the selector counts
        # frames waiting for the key after them: batches of (seq (n,), positions (n, J', 3)), joined only
        # when a key can rebuild some (once per key, not at every batch)
        self._waiting: list[tuple[NDArray, NDArray]] = []
        self._keys = np.zeros(0, dtype=np.int64)  # the latest keys: the one before the oldest waiting frame on
        self._poses = np.zeros((0, len(self.joints), 3))
        self._newest = -1  # the newest frame given

    def frames(self, seq: NDArray, positions: NDArray) -> tuple[NDArray, NDArray]:
        """Frames (n,) (n, J, 3) in sequence order; returns (seq, error) of those that can be rebuilt now."""
        if len(seq):
            self._newest = int(seq[-1])
            pos = np.asarray(positions, dtype=np.float64)[:, self.joints]
            self._waiting.append((np.asarray(seq, dtype=np.int64), pos))
        return self._ready()

    def key(self, seq: int, pose: NDArray) -> tuple[NDArray, NDArray]:
        """A committed key: its frame and pose (J, 3); returns (seq, error) of the frames it completes."""
        self._keys = np.append(self._keys, int(seq))
        self._poses = np.concatenate([self._poses, np.asarray(pose, dtype=np.float64)[None, self.joints]])
        return self._ready()

    def _ready(self) -> tuple[NDArray, NDArray]:
        if not len(self._keys) or not self._waiting or self._waiting[0][0][0] > self._keys[-1]:
            return np.zeros(0, dtype=np.int64), np.zeros(0)  # no waiting frame has a key at or after it
        waiting = np.concatenate([w[0] for w in self._waiting])
        positions = np.concatenate([w[1] for w in self._waiting])
        done = waiting <= self._keys[-1]
        seq, pos = waiting[done], positions[done]
        self._waiting = [(waiting[~done], positions[~done])] if not done.all() else []
        # each frame between the last key at or before it and the first key after it (held before the first)
        right = np.clip(np.searchsorted(self._keys, seq, side="left"), 0, len(self._keys) - 1)
        left = np.clip(np.searchsorted(self._keys, seq, side="right") - 1, 0, len(self._keys) - 1)
        k0, k1 = self._keys[left], self._keys[right]
        a = np.where(k1 > k0, (seq - k0) / np.maximum(k1 - k0, 1), 0.0)[:, None, None]
        rebuilt = (1.0 - a) * self._poses[left] + a * self._poses[right]
        error = np.sqrt(((pos - rebuilt) ** 2).sum(axis=2).mean(axis=1))
        # keep the keys from the last one before the next frame to rebuild (waiting, or still to come) on
        following = self._waiting[0][0][0] if self._waiting else self._newest + 1
        first = max(int(np.searchsorted(self._keys, following, side="right")) - 1, 0)
        self._keys, self._poses = self._keys[first:], self._poses[first:]
        return seq, error
