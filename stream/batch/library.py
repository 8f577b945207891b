"""A library of clips: the files, folders (searched recursively) and globs named, each clip with
the frame count its header gives (to schedule long clips first), its content hash (to resume)
and a result name no other clip of the run shares."""

from __future__ import annotations

import glob
import hashlib
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from replay.errors import MocapFormatError
from replay.formats.load import MOTION_SUFFIXES, find_asf

__all__ = ["Clip", "content_hash", "find_clips", "frame_count", "is_glob"]

_GLOB = re.compile(r"[*?\[]")


@dataclass(frozen=True)
class Clip:
    """One clip of a run: ``path`` as named or found, ``name`` the stem of its result file
    (the file's stem and a hash of its absolute path), ``frames`` its header's frame count
    (0 when the header does not say)."""

    path: Path
    name: str
    frames: int


def find_clips(paths: Sequence[str]) -> list[Clip]:
    """The clips named by ``paths``: files as given, the .bvh and .amc files under folders, the
    matches of globs (``**`` spans folders; a leading ``~`` is the home folder, as a shell would
    expand it outside quotes); each once, in the order named (folders and globs sorted).
    ValueError, one line, for a path that is not there (before any work: a file that cannot be
    read is reported when read) and for a folder or glob with no motion files."""
    files: list[Path] = []
    for p in paths:
        p = os.path.expanduser(p)
        path = Path(p)
        if path.is_dir():
            found = sorted(f for f in path.rglob("*") if f.suffix.lower() in MOTION_SUFFIXES and f.is_file())
            if not found:
                raise ValueError(f"{p}: no .bvh or .amc files in this folder")
            files += found
        elif is_glob(p):
            matched = sorted(Path(f) for f in glob.glob(p, recursive=True) if Path(f).suffix.lower() in MOTION_SUFFIXES)
            if not matched:
                raise ValueError(f"{p}: no .bvh or .amc files match")
            files += matched
        elif not path.exists():
            raise ValueError(f"{p}: no such file or folder")
        else:
            files.append(path)
    seen: set[Path] = set()
    clips = []
    for f in files:
        resolved = f.resolve()
        if resolved in seen:
            continue
        seen.add(resolved)
        tag = hashlib.sha1(os.fsencode(resolved)).hexdigest()[:10]
        clips.append(Clip(path=f, name=f"{f.stem}-{tag}", frames=frame_count(f)))
    return clips


def is_glob(p: str) -> bool:
    """Whether ``p`` is a pattern (``*``, ``?`` or ``[``) rather than a path that is there."""
    return bool(_GLOB.search(p)) and not Path(p).exists()


def frame_count(path: Path) -> int:
    """Frames by the header: BVH's ``Frames:`` line, or the AMC's frame-number lines; 0 when
    the file cannot be read or does not say (the run reports it when the clip is read)."""
    try:
        if path.suffix.lower() == ".bvh":
            with open(path, "rb") as f:
                for n, line in enumerate(f):
                    if line.strip().lower().startswith(b"frames:"):
                        return int(line.split(b":", 1)[1])
                    if n > 100_000:
                        break
            return 0
        with open(path, "rb") as f:
            return sum(1 for line in f if line.strip().isdigit())
    except (OSError, ValueError):
        return 0


def content_hash(path: Path) -> str:
    """SHA-256 of the clip's bytes (and, for AMC, its ASF skeleton's): a result is reused only
    for the same content. OSError when the file cannot be read; an AMC without its one ASF
    hashes the trial alone (reading it then fails, and is reported)."""
    h = hashlib.sha256()
    parts = [path]
    if path.suffix.lower() == ".amc":
        try:
            parts.append(find_asf(path))
        except (MocapFormatError, OSError):
            pass
    for part in parts:
        with open(part, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()
