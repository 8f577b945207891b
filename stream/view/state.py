"""One stream's state in the Rerun view (:class:`StreamView`) and the batches it buffers until the
sink's next flush. Plain values: the sink (stream/view/sink.py) reads and updates them."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from stream.view.layout import GHOSTS, STRIP
from stream.view.signals import KeyedError

__all__ = ["Frames", "Key", "Scores", "StreamView", "Timing"]


class Frames(NamedTuple):
    """A processed batch waiting to be sent: seq (n,), positions (n, J, 3), the first three PCA
    coordinates (n, 3), clusters (n,), the PCA dimension in use."""

    seq: np.ndarray
    positions: np.ndarray
    y3: np.ndarray
    labels: np.ndarray
    pca_dims: float


class Timing(NamedTuple):
    seq: np.ndarray
    latency_ms: np.ndarray
    rate: np.ndarray  # frames per second of each frame's batch


class Scores(NamedTuple):
    seq: np.ndarray
    scores: np.ndarray


class Key(NamedTuple):
    """A keyframe as the view keeps it: frame, time in s, cluster, pose (J, 3) in metres."""

    seq: int
    time: float
    cluster: int
    pose: np.ndarray


@dataclass
class StreamView:
    """One stream's state in the view: its rate, scale and bones, what waits to be sent, what is shown."""

    fps: float
    scale: float  # metres per file unit
    pairs: np.ndarray  # (B, 2) bones
    height: float | None = None  # metres, from the first frame
    keys: int = 0
    retracts: int = 0
    pending: dict = field(default_factory=dict)  # candidate id -> Key, announced and not yet settled
    candidate_score: dict = field(default_factory=dict)  # candidate id -> the value its cross was drawn at
    recent_keys: deque = field(default_factory=lambda: deque(maxlen=max(GHOSTS, STRIP)))
    recent_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    recent_label: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    box: tuple | None = None  # the pose space's current centre and half-sizes (figures.pose_frame)
    centres: np.ndarray | None = None  # (k, 3) the latest K-means centres, unscaled
    last_pos: np.ndarray | None = None
    frames: list[Frames] = field(default_factory=list)
    buffered: int = 0  # frames in ``frames``
    timing: list[Timing] = field(default_factory=list)
    scores: list[Scores] = field(default_factory=list)  # the selector's signal: cosine scores or errors (cm)
    errors: KeyedError | None = None  # the error selector's: each frame's error by the committed keys
    flushed: float = 0.0
