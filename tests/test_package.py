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


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at the top or inside a function (absolute names)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import"
            out.add(node.module or "")
    return out


# what each sub-package may not import (the data flow: replay -> features -> selection -> live -> adapters)
ADAPTERS = (
    "stream.sources",
    "stream.sinks",
    "stream.view",
    "stream.cli",
    "stream.loop",
    "stream.batch",
    "stream.cluster",
)
FORBIDDEN = {
    "replay": ("stream",),
    "stream/features": ("stream.selection", "stream.live", "stream.evaluation", *ADAPTERS),
    "stream/selection": ("stream.live", "stream.evaluation", *ADAPTERS),
    "stream/live": ("stream.evaluation", *ADAPTERS),
    "stream/evaluation": ADAPTERS,
    # adapters know the core's ports and the wire, not the monitor or the loop that runs them
    "stream/sources": ("stream.sinks", "stream.view", "stream.cli", "stream.loop", "stream.live.monitor"),
    "stream/sinks": ("stream.sources", "stream.view", "stream.cli", "stream.loop", "stream.live.monitor"),
    # the monitors on NATS: a source and a sink of their own, beside the others
    "stream/cluster": (
        "stream.sources",
        "stream.sinks",
        "stream.view",
        "stream.cli",
        "stream.loop",
        "stream.live.monitor",
    ),
    # who runs what, and what a takeover hands the processors: pure
    "stream/cluster/assign.py": ("nats", "replay.playback", "socket", "asyncio", "stream.live"),
    "stream/cluster/takes.py": ("nats", "replay.playback", "socket", "asyncio", "stream.live"),
    "stream/live/ports.py": ("stream.live.monitor", "stream.live.processor", "stream.loop"),
    "stream/live/selector.py": ("stream.live.config", "stream.live.processor"),
    # the recorded motion's math and formats know no wire; the wire no sockets
    "replay/formats": ("replay.wire", "replay.playback", "zmq", "socket"),
    "replay/skeleton.py": ("replay.wire", "replay.playback"),
    "replay/kinematics.py": ("replay.wire", "replay.playback"),
    "replay/humanoid.py": ("replay.wire", "replay.playback"),
    "replay/bonemap.py": ("replay.wire", "replay.playback"),
    # the names alone, for Blender's own Python too (the live-link add-on ships it): the standard library only
    "replay/bonenames.py": ("numpy", "scipy", "replay", "stream"),
    "replay/body.py": ("replay.wire", "replay.playback", "replay.formats"),
    "replay/wire": ("replay.playback", "zmq", "socket", "pythonosc", "nats", "asyncio"),
    # library runs: evaluation and extraction on workers; no live adapters, no viewer, no command line
    "stream/batch": ("stream.sources", "stream.sinks", "stream.view", "stream.cli", "stream.loop"),
}
# and no socket library or viewer in the math and the sans-IO core
NO_IO = ("zmq", "pythonosc", "rerun", "socket", "distributed", "dask", "nats")
for pure in ("stream/features", "stream/selection", "stream/live", "stream/evaluation"):
    FORBIDDEN[pure] += NO_IO


def test_each_sub_package_imports_only_upstream():
    checked = 0
    for folder, forbidden in FORBIDDEN.items():
        where = ROOT / folder
        for path in [where] if where.is_file() else where.rglob("*.py"):
            checked += 1
            for name in _imports(path):
                bad = [f for f in forbidden if name == f or name.startswith(f + ".")]
                assert not bad, f"{path.relative_to(ROOT)} imports {name}"
    assert checked >= 30


def test_the_sans_io_core_imports_no_socket_library_or_viewer():
    code = (
        "import sys, stream.live.monitor, stream.live.processor, stream.live.events, stream.live.ports, "
        "stream.methods, stream.evaluation.evaluate; "
        "print(sorted(m for m in ('zmq', 'pythonosc', 'rerun') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def _module_graph() -> dict[str, set[str]]:
    """replay's and stream's modules and, for each, the modules it imports (anywhere in the file,
    under ``TYPE_CHECKING`` too; ``from package import name`` counts as the module ``name`` when
    it is one)."""
    modules = {}
    for package in ("replay", "stream"):
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {resolve(a.name) or "" for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                targets |= {resolve(f"{node.module}.{a.name}") or "" for a in node.names}
        graph[name] = targets - {"", name}
    return graph


def test_no_import_circles_at_run_time_or_for_the_type_checker():
    graph = _module_graph()
    assert len(graph) >= 80
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        if module in path:
            raise AssertionError("import circle: " + " -> ".join(path[path.index(module) :] + [module]))
        if module in done:
            return
        for target in sorted(graph[module]):
            visit(target, path + [module])
        done.add(module)

    for module in sorted(graph):
        visit(module, [])


def test_no_module_over_450_lines():
    long = {
        str(p.relative_to(ROOT)): n
        for package in ("replay", "stream")
        for p in (ROOT / package).rglob("*.py")
        if (n := len(p.read_text().splitlines())) > 450
    }
    assert not long, long
