"""Build the add-on's zip: ``python -m stream.blender.bundle [OUT]`` (``make addon``), one folder
``kfm_live_link/`` with the add-on's modules and :mod:`replay.bonenames`, which Blender installs
from disk. This module is the build, not part of the add-on."""

from __future__ import annotations

import sys
import zipfile
from pathlib import Path

__all__ = ["FILES", "build"]

HERE = Path(__file__).resolve().parent
#: What the zip holds, by its name inside the add-on's folder.
FILES = {
    "__init__.py": HERE / "__init__.py",
    "link.py": HERE / "link.py",
    "scene.py": HERE / "scene.py",
    "ui.py": HERE / "ui.py",
    "bonenames.py": HERE.parents[1] / "replay" / "bonenames.py",
}
FOLDER = "kfm_live_link"


def build(out: Path) -> Path:
    """Write the zip to ``out``; ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name, path in FILES.items():
            z.write(path, f"{FOLDER}/{name}")
    return out


if __name__ == "__main__":
    print(build(Path(sys.argv[1] if len(sys.argv) > 1 else f"build/{FOLDER}.zip")))
