"""What a motion file or a wire message may declare: the bounds, and numbers as ASCII decimal.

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

Numbers are ASCII decimal only: ``12``, ``-0.5``, ``.25``, ``1e-3``; not
``nan``, ``inf``, ``1_000``, ``0x10`` or other scripts' digits (which
Python's ``int`` and ``float`` would take).
"""

from __future__ import annotations

import math
import re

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
    "ascii_float",
    "ascii_int",
    "check_size",
    "fps_problem",
    "number_problem",
    "within_bounds",
]

MIN_FPS = 0.1
MAX_FPS = 10_000.0
MAX_VALUE = 1e9
MAX_JOINTS = 4096
JOINT_FRAMES_PER_BYTE = 1.0
JOINT_FRAMES_FREE = 200_000

_FLOAT = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,4})?\Z")
_INT = re.compile(r"[0-9]{1,18}\Z")


def ascii_float(word: str) -> float | None:
    """``word`` as a float if it is an ASCII decimal number, finite and within
    :data:`MAX_VALUE`; else None."""
    if not _FLOAT.match(word):
        return None
    x = float(word)
    return x if abs(x) <= MAX_VALUE else None


def ascii_int(word: str) -> int | None:
    """``word`` as a non-negative int if it is ASCII digits (at most 18 of them); else None."""
    return int(word) if _INT.match(word) else None


def number_problem(word: str) -> str:
    """Why :func:`ascii_float` refuses ``word``: one phrase for an error message."""
    try:
        x = float(word)
    except (ValueError, OverflowError):
        return f"non-numeric value {word!r}"
    if not word.isascii() or "_" in word:
        return f"non-numeric value {word!r} (numbers are ASCII decimal)"
    if not math.isfinite(x):
        return f"non-finite value {word!r}"
    if abs(x) > MAX_VALUE:
        return f"value {word} is beyond +-{MAX_VALUE:g}"
    return f"{word!r} is not a plain decimal number"


def within_bounds(values: NDArray) -> NDArray[np.bool_]:
    """Per row of ``values`` (n, ...), whether every entry is finite and within :data:`MAX_VALUE`."""
    v = np.abs(values.reshape(len(values), -1))
    return (v <= MAX_VALUE).all(axis=1)  # nan compares False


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
