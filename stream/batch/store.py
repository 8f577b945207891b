"""A run's output folder: one result file per clip, written as each finishes, the summary and a
CSV table.

``DIR/clips/<name>.json`` holds ``{"kind", "clip", "content_sha256", "settings",
"settings_sha256", "result"}``: the clip's path, the hash of its content and of the run's
settings, and the document ``kfm extract --json`` or ``kfm evaluate --json`` gives for it. Every
file is written to a temporary name in the same folder and renamed into place, so a crash leaves
either the whole file or none. A later run with the same folder reuses a result only when its
kind, content hash and settings hash all match.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from stream.batch.library import Clip

__all__ = ["ResultStore", "settings_hash", "write_atomic"]


def settings_hash(kind: str, settings: dict[str, Any]) -> str:
    """SHA-256 of the run's kind and settings, as canonical JSON."""
    return hashlib.sha256(json.dumps([kind, settings], sort_keys=True).encode()).hexdigest()


def write_atomic(path: Path, text: str) -> None:
    """``text`` to ``path``: a temporary file in the same folder, flushed, then renamed over it."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class ResultStore:
    """The folder ``out`` of a run of ``kind`` ("extract" or "evaluate") with ``settings``."""

    def __init__(self, out: Path, kind: str, settings: dict[str, Any]) -> None:
        self.out, self.kind, self.settings = Path(out), kind, settings
        self.settings_sha256 = settings_hash(kind, settings)
        self.clips = self.out / "clips"
        try:
            self.clips.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"--out {out}: cannot make the folder ({e.strerror})") from None
        if not os.access(self.clips, os.W_OK):
            raise ValueError(f"--out {out}: not writable")

    def path(self, clip: Clip) -> Path:
        return self.clips / f"{clip.name}.json"

    def done(self, clip: Clip, content: str) -> dict[str, Any] | None:
        """The stored result for ``clip``, if there is one for this content and these settings."""
        try:
            doc = json.loads(self.path(clip).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        same = (
            isinstance(doc, dict)
            and doc.get("kind") == self.kind
            and doc.get("content_sha256") == content
            and doc.get("settings_sha256") == self.settings_sha256
            and "result" in doc
        )
        return doc["result"] if same else None

    def write(self, clip: Clip, content: str, result: dict[str, Any]) -> None:
        doc = {
            "kind": self.kind,
            "clip": os.fspath(clip.path),
            "content_sha256": content,
            "settings": self.settings,
            "settings_sha256": self.settings_sha256,
            "result": result,
        }
        write_atomic(self.path(clip), json.dumps(doc, indent=1) + "\n")

    def write_summary(self, doc: dict[str, Any]) -> Path:
        path = self.out / "summary.json"
        write_atomic(path, json.dumps(doc, indent=1) + "\n")
        return path

    def write_table(self, header: list[str], rows: list[list[Any]]) -> Path:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        path = self.out / "results.csv"
        write_atomic(path, buffer.getvalue())
        return path
