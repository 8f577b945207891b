"""Rerun: recordings read back, verified, and rendered by a real headless viewer."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA, needs_shared

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
KFM, RERUN = str(BIN / "kfm"), str(BIN / "rerun")


def read_rrd(path: Path) -> dict[str, list]:
    """Entity path -> its non-static record batches."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static:
            out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def column(batches, name) -> list:
    return [v for b in batches if name in b.schema.names for v in b.column(name).to_pylist()]


def no_display() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo.rrd"
    r = subprocess.run([KFM, "demo", "--save", str(out)], capture_output=True, text=True, timeout=120, env=no_display())
    assert r.returncode == 0, r.stderr
    return out, r


@pytest.mark.slow
def test_demo_recording_holds_what_the_monitor_saw(demo):
    path, run = demo
    events = [line.split() for line in run.stdout.splitlines()[1:]]
    seqs = [int(e[0]) for e in events]
    assert len(seqs) > 5 and f"{len(seqs)} keyframes" in run.stderr
    data = read_rrd(path)
    for entity in (
        "/demo/skeleton",
        "/demo/pose_space/frames",
        "/demo/pose_space/centres",
        "/demo/pose_space/trail",
        "/demo/series/score",
        "/demo/series/motion_energy",
        "/demo/series/cluster",
        "/demo/series/pca_dims",
        "/demo/series/latency_ms",
        "/demo/series/keyframe",
        "/demo/log",
    ):
        assert entity in data, entity
    frames = column(data["/demo/skeleton"], "frame")
    assert sorted(frames) == list(range(471))  # one skeleton row per processed frame
    ghosts = sorted(int(p.rsplit("/", 1)[1]) for p in data if p.startswith("/demo/keyframes/"))
    assert ghosts == list(range(len(seqs)))
    ghost_frames = sorted(column(data[f"/demo/keyframes/{g}"], "frame")[0] for g in ghosts)
    assert ghost_frames == sorted(seqs)  # each ghost at its keyframe's time
    lines = column(data["/demo/log"], "TextLog:text")
    assert sorted(int(re.match(r"\['?keyframe (\d+)", str(x)).group(1)) for x in lines) == sorted(seqs)
    ids = np.concatenate(
        [np.asarray(x, dtype=int) for x in column(data["/demo/pose_space/frames"], "Points3D:class_ids")]
    )
    assert ids.min() >= 0 and ids.max() < 8  # valid cluster ids, k = 8
    r = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "verified without error" in (r.stdout + r.stderr)


def _bright_share(png: Path) -> float:
    """Share of bright pixels in the main 3D view (below the menu bar, left of the side panels)."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    h, w = rgb.shape[:2]
    view = rgb[int(0.08 * h) : int(0.93 * h), : int(0.58 * w)]
    return float((view.max(axis=2) > 150).mean())


def _drawn(rrd: Path, png: Path, frame: int = 200) -> float:
    """Render ``rrd`` in a real headless viewer and return :func:`_bright_share` of it.

    First the CLI the issue names, ``rerun --headless --screenshot-to``: it must exit 0 with a PNG. It
    shoots after a fixed number of frames, while the viewer may still be fetching chunks (then only the
    dim floor grid shows), so the drawing itself is checked through the viewer's own client: open the
    file, stop at ``frame``, and take screenshots until the chunks have arrived (about a second)."""
    import rerun.experimental as rx

    r = subprocess.run(
        [RERUN, "--headless", "--screenshot-to", str(png), "--window-size", "1280x720", str(rrd)],
        capture_output=True,
        text=True,
        timeout=180,
        env=no_display(),
    )
    assert r.returncode == 0 and png.is_file() and png.stat().st_size > 10_000, r.stderr[-2000:]
    share = _bright_share(png)
    if share > 0.003:
        return share
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    viewer = rx.ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True, executable_path=RERUN)
    try:
        viewer.open(str(rrd))
        viewer.set_time("frame", sequence=frame, play_state="paused")
        deadline = time.monotonic() + 60
        while share <= 0.003 and time.monotonic() < deadline:
            viewer.save_screenshot(str(png))  # blocks until painted
            share = _bright_share(png)
    finally:
        viewer.quit()
    return share


@pytest.mark.slow
@needs_shared
@pytest.mark.skipif(
    shutil.which("vulkaninfo") is None and not Path("/usr/share/vulkan/icd.d").is_dir(),
    reason="needs Mesa's Vulkan drivers (installed by .ci/run)",
)
def test_a_real_viewer_renders_the_monitor_and_compare_recordings(demo, tmp_path):
    path, _ = demo
    assert _drawn(path, tmp_path / "monitor.png") > 0.003  # skeletons drawn, not a blank view (measured ~2%)
    cmp = tmp_path / "cmp.rrd"
    r = subprocess.run(
        [KFM, "compare", str(DATA / "bvh" / "bandai_1_kick_normal_001.bvh"), "--rerun", "save", str(cmp)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("LRI keyframes:") and "Cartesian keyframes:" in r.stdout
    data = read_rrd(cmp)
    assert {"/lri/skeleton", "/original/skeleton", "/cartesian/skeleton"} <= set(data)
    assert _drawn(cmp, tmp_path / "compare.png") > 0.003


@pytest.mark.slow
def test_make_demo_from_a_clean_state_within_a_minute():
    target = ROOT / "demo.rrd"
    target.unlink(missing_ok=True)
    t0 = time.monotonic()
    r = subprocess.run(["make", "-s", "demo"], cwd=ROOT, capture_output=True, text=True, timeout=120, env=no_display())
    elapsed = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    assert elapsed < 60 and target.is_file()
    assert "keyframes" in r.stderr and "open it with" in r.stderr
    target.unlink()


def test_monitor_rerun_flag_and_help():
    r = subprocess.run([KFM, "monitor", "--rerun", "bogus"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown mode 'bogus'" in r.stderr and "Traceback" not in r.stderr
    for cmd in ("demo", "compare"):
        r = subprocess.run([KFM, cmd, "--help"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and r.stdout.startswith(f"usage: kfm {cmd}")


def test_the_processor_never_imports_rerun():
    code = (
        "import sys, numpy as np; from replay import load_motion; from replay.data import DEMO_CLIP; "
        "from stream import KeyframeProcessor; m = load_motion(DEMO_CLIP); p = KeyframeProcessor(m.skeleton, m.fps); "
        "p.learn_many(m.positions); p.flush(); print('rerun' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "False", r.stderr


def test_serve_binds_loopback_and_ends_with_the_monitor():
    import socket
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        grpc_port = s.getsockname()[1]
    mocap = f"tcp://127.0.0.1:{grpc_port + 1 if grpc_port < 65000 else grpc_port - 1}"
    mon = subprocess.Popen(
        [
            KFM,
            "monitor",
            "--zmq",
            mocap,
            "--events",
            "",
            "--until-end",
            "--stats-every",
            "0",
            "--rerun",
            "serve",
            str(grpc_port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=no_display(),
    )
    try:
        line = mon.stderr.readline()
        assert f"serving rerun+http://127.0.0.1:{grpc_port}/proxy" in line and "http://127.0.0.1:9090/" in line
        deadline = time.monotonic() + 60
        while True:  # the web viewer answers on loopback once its server is up
            try:
                with urllib.request.urlopen("http://127.0.0.1:9090/", timeout=5) as page:
                    assert page.status == 200
                break
            except OSError:
                assert time.monotonic() < deadline, "no web viewer on 127.0.0.1:9090"
                time.sleep(0.2)
        r = subprocess.run(
            [KFM, "replay", str(ROOT / "replay" / "data" / "cmu_16_15_mb75.bvh"), "--zmq", mocap, "--speed", "8"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        mon.wait(60)
        assert mon.returncode == 0
    finally:
        if mon.poll() is None:
            mon.kill()
        mon.stdout.close()
        mon.stderr.close()
    left = subprocess.run(["pgrep", "-f", f"--port {grpc_port}"], capture_output=True, text=True)
    assert left.stdout.strip() == ""  # the viewer server ended with the monitor


def test_the_background_sink_keeps_order_copies_what_it_is_handed_and_reports_a_failure():
    from stream.view.background import BackgroundSink

    class Calls:  # what the wrapped sink was asked, in order (the real RerunSink is read back above)
        def __init__(self):
            self.log = []

        def frames(self, stream, seq, positions, y, labels, pca_dims):
            self.log.append((stream, seq.tolist(), positions.tolist()))

        def scores(self, stream, seq, scores):
            raise RuntimeError("the viewer broke")

        def flush(self, stream=None):
            self.log.append("flushed")

    inner = Calls()
    sink = BackgroundSink(inner, size=4)  # a small queue: the caller waits for room, nothing is dropped
    ring = np.zeros((1, 2, 3))
    for k in range(20):
        ring[:] = k  # the processor reuses its ring: the sink must have copied it
        sink.frames("s", np.array([k]), ring, np.zeros((1, 3)), np.zeros(1), 3)
    sink.flush()
    assert [entry[1] for entry in inner.log[:-1]] == [[k] for k in range(20)] and inner.log[-1] == "flushed"
    assert all(entry[2] == np.full((1, 2, 3), k).tolist() for k, entry in enumerate(inner.log[:-1]))
    sink.scores("s", np.array([0]), np.array([0.5]))
    with pytest.raises(RuntimeError, match="the viewer broke"):
        sink.flush()
    sink.close()
