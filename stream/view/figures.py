"""The view's geometry and colours, as arrays: no viewer, no I/O.

What the Rerun sink (:mod:`stream.view.sink`) and ``kfm compare`` (:mod:`stream.view.compare`) draw is
computed here, so it is the same in both and testable without a viewer: bones as line segments,
the ground point a performer view follows, the film strip's layout, the ghosts' fading and the
cluster colours shared by the pose space, the strip and the cluster lanes.
"""

from __future__ import annotations

import colorsys

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BACKGROUND",
    "GHOST",
    "LIVE",
    "bone_pairs",
    "bones",
    "cluster_colour",
    "cluster_colours",
    "fade",
    "ground_point",
    "height_of",
    "strip_layout",
]

#: The live skeleton: near white, the brightest thing in the performer view.
LIVE = (235, 240, 250)
#: Older keyframe ghosts, before fading.
GHOST = (150, 155, 170)
#: The viewer's dark background, that ghosts fade towards.
BACKGROUND = (18, 18, 20)


def cluster_colours(k: int = 64) -> list[tuple[int, int, int]]:
    """Fixed, well-separated colours by cluster id (golden-ratio hues), stable across refits."""
    rgb = [colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.75, 0.95) for i in range(k)]
    return [(int(255 * r), int(255 * g), int(255 * b)) for r, g, b in rgb]


_COLOURS = cluster_colours()


def cluster_colour(cluster: int | None) -> tuple[int, int, int]:
    """The colour of cluster ``cluster`` (ids wrap after 64); grey for None or -1 (no model yet)."""
    return GHOST if cluster is None or cluster < 0 else _COLOURS[int(cluster) % len(_COLOURS)]


def bone_pairs(parents: NDArray[np.integer]) -> NDArray[np.intp]:
    """(B, 2) joint indices (parent, child) of every bone, B = joints without a parent removed."""
    parents = np.asarray(parents)
    child = np.flatnonzero(parents >= 0)
    return np.stack([parents[child], child], axis=1).astype(np.intp)


def bones(positions: NDArray[np.floating], pairs: NDArray[np.intp]) -> NDArray[np.floating]:
    """Bones as segments: positions (..., J, 3) -> (..., B, 2, 3), each bone from parent to child."""
    return np.asarray(positions)[..., pairs, :]


def ground_point(positions: NDArray[np.floating]) -> NDArray[np.floating]:
    """The root's projection on the floor: positions (T, J, 3), +Y up -> (T, 3) with y = 0."""
    g = np.array(positions[:, 0], dtype=float)
    g[:, 1] = 0.0
    return g


def height_of(pose: NDArray[np.floating]) -> float:
    """A pose's vertical extent (J, 3) -> scalar, in the pose's units; 1.7 when it is flat (unknown)."""
    y = np.asarray(pose)[:, 1]
    extent = float(y.max() - y.min()) if len(y) else 0.0
    return extent if extent > 1e-6 else 1.7


def strip_layout(poses: NDArray[np.floating], spacing: float) -> NDArray[np.floating]:
    """The film strip: poses (m, J, 3) moved so that pose i stands with its root's ground point at
    (i * spacing, 0, 0), in time order left to right; heights and headings are kept."""
    poses = np.asarray(poses, dtype=float)
    offset = poses[:, :1].copy()
    offset[..., 1] = 0.0
    slots = np.zeros((len(poses), 1, 3))
    slots[:, 0, 0] = np.arange(len(poses)) * spacing
    return poses - offset + slots


def fade(colour: tuple[int, int, int], age: int, count: int, floor: float = 0.2) -> tuple[int, int, int]:
    """``colour`` faded towards :data:`BACKGROUND` with ``age`` (0 = newest, full strength) out of
    ``count`` ghosts; the oldest keeps ``floor`` of its strength."""
    c = _faded(np.asarray(colour, dtype=float), np.asarray(_strength(age, count, floor)))
    return (int(c[0]), int(c[1]), int(c[2]))


def _strength(age, count: int, floor: float):
    """What a colour keeps at ``age`` (0 = newest) of ``count``: 1 down to ``floor`` for the oldest."""
    return 1.0 - (1.0 - floor) * (age / max(1, count - 1))


def _faded(rgb: NDArray, keep: NDArray) -> NDArray:
    """Colours (..., 3) keeping ``keep`` (...) of their strength over :data:`BACKGROUND`, rounded."""
    background = np.asarray(BACKGROUND, dtype=float)
    return np.round(background + np.asarray(keep)[..., None] * (rgb - background))


#: The pose space is drawn in a box of these half-sizes, wide as its panel is (the first PCA
#: coordinate, the one of most variance, across): coordinates are scaled to the current spread.
POSE_BOX = np.array([2.0, 1.0, 1.0])


def pose_frame(y: NDArray, previous: tuple[NDArray, NDArray] | None, follow: float = 0.25) -> tuple[NDArray, NDArray]:
    """Where the pose space's box sits on coordinates ``y`` (n, 3), oldest first: per axis, its centre
    midway between the 5th and 95th percentiles of the newest quarter and its half-size half their
    distance (robust: an early
    refit's standardisation can throw a few frames a thousand times further than the rest), each
    followed smoothly (``follow`` of the way per call) from ``previous``, so that a refit that
    rescales the basis does not make the picture jump."""
    if not len(y):
        return previous if previous is not None else (np.zeros(3), np.ones(3))
    y = y[-max(60, len(y) // 4) :]  # the newest: the older ones were projected by earlier refits' bases
    low, high = np.percentile(y, [5, 95], axis=0)
    centre = (low + high) / 2
    size = np.maximum((high - low) / 2, 1e-9) / POSE_BOX
    if previous is None:
        return centre, size
    return previous[0] + follow * (centre - previous[0]), previous[1] + follow * (size - previous[1])


def in_box(y: NDArray, frame: tuple[NDArray, NDArray]) -> NDArray:
    """Coordinates (n, 3) in the pose-space box of ``frame`` (:func:`pose_frame`); a point beyond it
    is drawn on its faces (clipped a little outside), so that no outlier takes the view away."""
    centre, size = frame
    return np.clip((y - centre) / size, -1.1 * POSE_BOX, 1.1 * POSE_BOX)


_RGB = np.array(_COLOURS, dtype=float)  # (64, 3) the cluster colours, for whole arrays of labels


def aged_colours(labels: NDArray, floor: float = 0.4) -> NDArray:
    """RGBA colours (n, 4) uint8 of points by cluster, oldest (first) fading towards the background:
    the newest at full strength, the oldest at ``floor`` of it."""
    rgb = _RGB[np.asarray(labels) % len(_RGB)]
    rgb[np.asarray(labels) < 0] = GHOST
    n = len(rgb)
    out = np.empty((n, 4), dtype=np.uint8)
    out[:, :3] = _faded(rgb, _strength(np.arange(n)[::-1], n, floor))  # the last is the newest
    out[:, 3] = 255
    return out
