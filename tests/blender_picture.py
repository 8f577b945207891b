"""The picture in docs/blender.md: the shipped clip replayed into a monitor, the live link keying it
in Blender, every committed key rendered at once by Workbench (``make blender-picture``).

    .venv/bin/python tests/blender_picture.py docs/img/blender_live_link.png
"""

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from test_blender_link import _live  # noqa: E402

if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/img/blender_live_link.png").resolve()
    with tempfile.TemporaryDirectory() as tmp:
        report, keys, _ = _live({"render": str(out)}, Path(tmp))
    from PIL import Image  # a palette of 64 colours: a quarter of the bytes, the same picture

    Image.open(out).convert("RGB").quantize(64).save(out, optimize=True)
    print(f"{out}: {len(keys)} keys of {report['rigs']['walk']['object']}")
