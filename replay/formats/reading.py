"""What the file readers share: a file's text, its numbers, and the motion from its local transforms.

Numbers are ASCII decimal only: ``12``, ``-0.5``, ``.25``, ``1e-3``; not ``nan``, ``inf``,
``1_000``, ``0x10`` or other scripts' digits (which Python's ``int`` and ``float`` would take), and
within :data:`replay.limits.MAX_VALUE`.
"""

from __future__ import annotations

import codecs
import math
import os
import re
from pathlib import Path

from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.kinematics import world_positions
from replay.limits import MAX_VALUE
from replay.skeleton import UNITS, Motion, Skeleton, body_height, guess_unit

__all__ = ["ascii_float", "ascii_int", "decode_text", "motion_from_local", "number_problem", "read_text"]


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


def read_text(path: str | os.PathLike) -> str:
    """A text file's contents (:func:`decode_text`); a file that cannot be read is a
    :class:`~replay.errors.MocapFormatError`."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise MocapFormatError(path, e.strerror or str(e)) from None
    return decode_text(data)


#: Byte-order marks Windows tools begin text files with, and the codec each one names.
_BOMS = ((codecs.BOM_UTF8, "utf-8"), (codecs.BOM_UTF16_LE, "utf-16-le"), (codecs.BOM_UTF16_BE, "utf-16-be"))


def decode_text(data: bytes) -> str:
    """Text from a file's bytes: UTF-8, or Latin-1 where it is not valid UTF-8 (old exports);
    a byte-order mark (UTF-8, as Notepad and .NET write it, or UTF-16, as PowerShell does) is
    taken off and names the encoding."""
    for bom, codec in _BOMS:
        if data.startswith(bom):
            data = data[len(bom) :]
            if codec != "utf-8":
                return data.decode(codec, errors="replace")  # a bad pair is a character the parser names
            break
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def motion_from_local(
    skeleton: Skeleton,
    translations: NDArray,
    rotations: NDArray,
    fps: float,
    source: str,
    unit: str | None = None,
    metres_per_unit: float | None = None,
) -> Motion:
    """A :class:`~replay.skeleton.Motion` from local translations (3, J, T) and rotations
    (4, J, T), component-major as the readers build them: forward kinematics, the body
    height, and the unit (guessed from the height when ``unit`` is None)."""
    positions = world_positions(skeleton.parents, translations, rotations)
    translations, rotations = translations.transpose(2, 1, 0), rotations.transpose(2, 1, 0)  # (T, J, .) views
    height = body_height(skeleton, positions, translations) if len(positions) else 1.0
    guessed = unit is None
    if unit is None:
        unit = guess_unit(height)
    return Motion(
        skeleton,
        positions,
        rotations,
        translations,
        fps=fps,
        unit=unit,
        metres_per_unit=UNITS[unit] if metres_per_unit is None else metres_per_unit,
        unit_guessed=guessed,
        source=source,
        height=height,
    )
