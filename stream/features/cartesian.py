"""Cartesian pose features: the thesis' baseline.

Root-relative world positions of the same joints the LRI features use
(:func:`~stream.features.lri.feature_graph`): ``positions`` (T, J, 3) -> (T, 3 (V - 1)),
in file units. Invariant to a global translation, not to rotation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton
from stream.features.lri import feature_graph

__all__ = ["Cartesian"]


class Cartesian:
    """Root-relative joint positions for one skeleton; call it on positions (T, J, 3)."""

    def __init__(self, skeleton: Skeleton, *, end_sites: bool = False, zero_length: bool = False) -> None:
        self.skeleton = skeleton
        self.joints = feature_graph(skeleton, end_sites=end_sites, zero_length=zero_length)[0]
        self._root = self.joints[0] if len(self.joints) else 0  # no joints: no features
        self._others = self.joints[1:]

    @property
    def n_features(self) -> int:
        return 3 * len(self._others)

    def __call__(self, positions: NDArray) -> NDArray:
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim == 2:
            positions = positions[None]
        rel = positions[:, self._others] - positions[:, self._root : self._root + 1]
        return rel.reshape(rel.shape[0], -1)
