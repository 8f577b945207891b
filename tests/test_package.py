"""Package shape: the public API, and stream may import replay but never the reverse."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import replay
import stream

ROOT = Path(__file__).resolve().parents[1]


def test_replay_never_imports_stream():
    for path in (ROOT / "replay").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            assert not any(n == "stream" or n.startswith("stream.") for n in names), f"{path} imports {names}"
    code = "import replay, replay.data, sys; print(sorted(m for m in sys.modules if m.split('.')[0] == 'stream'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_public_api_is_pinned():
    assert sorted(replay.__all__) == [
        "AMC_DEFAULT_FPS",
        "MocapFormatError",
        "Motion",
        "Skeleton",
        "UNITS",
        "body_height",
        "body_root",
        "find_asf",
        "forward_kinematics",
        "load_motion",
        "parse_bvh",
        "read_amc",
        "read_asf",
        "read_bvh",
        "write_bvh",
    ]
    assert sorted(stream.__all__) == [
        "BLEND",
        "Cartesian",
        "FEATURES",
        "KeyframeEvent",
        "KeyframeProcessor",
        "Keyframes",
        "LRI",
        "PCA",
        "ProcessorConfig",
        "components_for",
        "cosine_turn",
        "extract_keyframes",
        "feature_graph",
        "feature_joints",
        "fit_pca",
        "pose_features",
        "select_in_clusters",
        "standardize",
    ]
    for module in (replay, stream):
        assert all(hasattr(module, name) for name in module.__all__)


def test_the_sans_io_core_imports_no_socket_library_or_viewer():
    import subprocess
    import sys

    code = (
        "import sys, stream.live.monitor, stream.live.processor, stream.live.events, stream.methods; "
        "print(sorted(m for m in ('zmq', 'pythonosc', 'rerun') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
