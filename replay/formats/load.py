"""Open any supported motion file by its extension."""

from __future__ import annotations

import os
from pathlib import Path

from replay.errors import MocapFormatError
from replay.formats.asfamc import read_amc
from replay.formats.bvh import read_bvh
from replay.skeleton import Motion

__all__ = ["find_asf", "load_motion", "MOTION_SUFFIXES"]

MOTION_SUFFIXES = (".bvh", ".amc")


def find_asf(amc: str | os.PathLike) -> Path:
    """The one ``.asf`` beside an AMC trial (folders hold one skeleton and its trials)."""
    folder = Path(amc).parent
    found = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".asf")
    if not found:
        raise MocapFormatError(amc, f"no .asf skeleton in {folder}; name one with --asf")
    if len(found) > 1:
        raise MocapFormatError(amc, f"{len(found)} .asf files in {folder}; name one with --asf")
    return found[0]


def load_motion(path: str | os.PathLike, asf: str | os.PathLike | None = None, fps: float | None = None) -> Motion:
    """Read a ``.bvh`` file or an ``.amc`` trial (on ``asf``, or the folder's one ``.asf``).

    ``fps`` overrides the frame rate (AMC files carry none: 120 by default).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if not p.is_file():
        raise MocapFormatError(path, "no such file" if not p.exists() else "not a file")
    if suffix == ".bvh":
        return read_bvh(p, fps=fps)
    if suffix == ".amc":
        return read_amc(p, asf if asf is not None else find_asf(p), fps=fps)
    raise MocapFormatError(path, f"unknown motion format {suffix or '(no extension)'!r}; expected .bvh or .amc")
