"""What a motion file or a wire message may declare: the bounds.

One place for the limits that the readers (:mod:`replay.formats.bvh`, :mod:`replay.formats.asfamc`),
the wire codec (:mod:`replay.wire`) and the command line enforce, so that
time and memory stay bounded by the input and no value reaches the maths that
could overflow it:

- frame rates from :data:`MIN_FPS` to :data:`MAX_FPS` (0.1 Hz to 10 kHz; the
  fastest optical systems record at 2 kHz);
- every number finite and at most :data:`MAX_VALUE` in magnitude (1e9 file
  units: a kilometre in micrometres; angles likewise, in degrees or radians);
- joints per skeleton at most :data:`MAX_JOINTS` (real rigs have 20 to 300);
- ``frames x joints`` of a file at most :data:`JOINT_FRAMES_PER_BYTE` per byte
  of the file plus :data:`JOINT_FRAMES_FREE`: every real file needs far less
  (the shared set: at most 0.06 per byte; a file written with one-digit
  values, at most about 0.5), while a file of joints without channels and a
  few bytes per frame would otherwise ask for memory that grows with the
  square of its size.

A file's numbers are read by :func:`replay.formats.reading.ascii_float` (ASCII decimal only).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError

__all__ = [
    "JOINT_FRAMES_FREE",
    "JOINT_FRAMES_PER_BYTE",
    "MAX_FPS",
    "MAX_JOINTS",
    "MAX_VALUE",
    "MIN_FPS",
    "check_size",
    "fps_problem",
    "within_bounds",
]

MIN_FPS = 0.1
MAX_FPS = 10_000.0
MAX_VALUE = 1e9
MAX_JOINTS = 4096
JOINT_FRAMES_PER_BYTE = 1.0
JOINT_FRAMES_FREE = 200_000


def within_bounds(values: NDArray) -> NDArray[np.bool_]:
    """Per row of ``values`` (n, ...), whether every entry is finite and within :data:`MAX_VALUE`."""
    v = values.reshape(len(values), -1)
    if v.size and -MAX_VALUE <= v.min() and v.max() <= MAX_VALUE:  # a nan is the least and the most
        return np.ones(len(v), dtype=bool)  # every row, found without a temporary the size of values
    return (np.abs(v) <= MAX_VALUE).all(axis=1)  # nan compares False


def fps_problem(fps: float) -> str | None:
    """Why ``fps`` is not a usable frame rate, or None."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)):
        return f"frame rate {fps!r} is not a number"
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        return f"frame rate {fps:g} Hz is outside {MIN_FPS:g} to {MAX_FPS:g} Hz"
    return None


def check_size(path: str, frames: int, joints: int, n_bytes: int, line: int) -> None:
    """Refuse a file whose ``frames x joints`` would not be bounded by its size (see :mod:`replay.limits`)."""
    if frames * joints > JOINT_FRAMES_PER_BYTE * n_bytes + JOINT_FRAMES_FREE:
        raise MocapFormatError(
            path,
            f"{frames} frames of {joints} joints from a file of {n_bytes} bytes: more "
            f"than {JOINT_FRAMES_PER_BYTE:g} joint-frames per byte (plus {JOINT_FRAMES_FREE:,}) "
            "cannot be a real capture",
            line,
        )
