"""Rerun: recordings read back, verified, and rendered by a real headless viewer."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from piped import PipeLines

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


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_ports(n: int) -> list[int]:
    """``n`` different free loopback ports (held together while the kernel picks them)."""
    sockets = [socket.socket() for _ in range(n)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def end_serving(proc: subprocess.Popen, grpc_port: int) -> str:
    """End a command that serves (``--rerun serve``) whatever state a test left it in: Ctrl-C, which
    ends its viewer server too, else killed. Returns the viewer servers of ``grpc_port`` still running
    after it had ended (what the command should have ended itself: pgrep's lines), and ends those, since
    a killed command cannot."""
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    left = subprocess.run(["pgrep", "-f", f"--port {grpc_port} "], capture_output=True, text=True).stdout.strip()
    for pid in left.split():
        subprocess.run(["kill", pid], capture_output=True)
    return left


@contextmanager
def serving(args: list[str], until: str, grpc_port: int):
    """``kfm ARGS``, a command that serves (``--rerun serve GRPC_PORT:...``), from when it has said
    ``until``: yields (the process, all it said). On leaving, however the caller left, it is ended
    (:func:`end_serving`); then no viewer server of ``grpc_port`` may have outlived it."""
    proc = subprocess.Popen(
        [KFM, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=no_display()
    )
    said = PipeLines(proc.stderr)
    try:
        said.line_with(until, 60)
        yield proc, said.text()
    finally:
        left = end_serving(proc, grpc_port)
        said.join(30)
    assert left == "", f"kfm {args[0]} left its viewer server running: {left}"


def no_display() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo.rrd"
    r = subprocess.run([KFM, "demo", "--save", str(out)], capture_output=True, text=True, timeout=120, env=no_display())
    assert r.returncode == 0, r.stderr
    return out, r


def by_frame(batches, name) -> dict[int, object]:
    """Frame -> the value of column ``name`` logged at it (the last, when several were)."""
    return {
        f: v
        for b in batches
        if name in b.schema.names
        for f, v in zip(b.column("frame").to_pylist(), b.column(name).to_pylist())
    }


@pytest.mark.slow
def test_demo_recording_holds_what_the_monitor_saw(demo):
    from stream.view.figures import GHOST, cluster_colour, fade
    from stream.view.layout import GHOSTS, STRIP

    path, run = demo
    events = [line.split() for line in run.stdout.splitlines()[1:]]
    seqs = [int(e[0]) for e in events]
    keys = {int(e[0]): (int(e[0]) / 120, int(e[2])) for e in events}  # frame -> (time, cluster); 120 fps
    assert len(seqs) > STRIP and f"{len(seqs)} keyframes" in run.stderr
    data = read_rrd(path)
    for entity in (
        "/demo/performer",
        "/demo/performer/skeleton",
        "/demo/performer/bones",
        "/demo/world/path",
        "/demo/pose_space/frames",
        "/demo/pose_space/centres",
        "/demo/pose_space/trail",
        "/demo/series/error",
        "/demo/series/price",
        "/demo/series/motion_energy",
        "/demo/series/pca_dims",
        "/demo/series/latency_ms",
        "/demo/series/frames_per_s",
        "/demo/series/keyframe",
        "/demo/series/cluster",
        "/demo/ghosts",
        "/demo/strip/bones",
        "/demo/strip/labels",
        "/demo/log",
    ):
        assert entity in data, entity
    for entity in ("/demo/performer", "/demo/performer/skeleton", "/demo/performer/bones"):
        assert sorted(column(data[entity], "frame")) == list(range(471)), entity  # one row per processed frame
    # the performer: a transform to the root's ground point, the bones relative to it
    ground = {f: v[0] for f, v in by_frame(data["/demo/performer"], "Transform3D:translation").items()}
    local = by_frame(data["/demo/performer/bones"], "LineStrips3D:strips")
    assert all(abs(g[1]) == 0.0 for g in ground.values())
    # the ghosts, re-logged at each key: the last GHOSTS keys' bones where they happened (the performer's
    # bones then, in the world), newest first, the current key in its cluster's colour, older ones fading
    b = len(local[0])
    ghosts = by_frame(data["/demo/ghosts"], "LineStrips3D:strips")
    colours = by_frame(data["/demo/ghosts"], "LineStrips3D:colors")
    assert sorted(ghosts) == seqs
    as_rgb = lambda packed: ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)  # noqa: E731
    for n, s in enumerate(seqs):
        shown = seqs[max(0, n - GHOSTS + 1) : n + 1][::-1]
        expected = np.concatenate([np.array(local[k]) + np.array(ground[k]) for k in shown])
        np.testing.assert_allclose(np.array(ghosts[s]), expected, atol=1e-5)
        rgb = [as_rgb(c) for c in colours[s]]
        assert rgb[:b] == [cluster_colour(keys[s][1])] * b
        assert rgb[b:] == [fade(GHOST, age, GHOSTS) for age in range(1, len(shown)) for _ in range(b)]
    # the strip, at each key: the last STRIP keys in time order, labelled time and cluster, left to right
    for n, s in enumerate(seqs):
        shown = seqs[max(0, n - STRIP + 1) : n + 1]
        labels = by_frame(data["/demo/strip/labels"], "Points3D:labels")[s]
        assert labels == [f"{keys[k][0]:.2f} s · {keys[k][1]}" for k in shown]
        xs = [x for x, _, _ in by_frame(data["/demo/strip/labels"], "Points3D:positions")[s]]
        assert np.all(np.diff(xs) > 0) and len(
            by_frame(data["/demo/strip/bones"], "LineStrips3D:strips")[s]
        ) == b * len(shown)
    # the cluster lanes: every processed frame once, at its cluster's height, in its colour
    lanes = by_frame(data["/demo/series/cluster"], "Scalars:scalars")
    lane_colours = by_frame(data["/demo/series/cluster"], "SeriesPoints:colors")
    assert sorted(lanes) == list(range(471))
    for f, (c,) in lanes.items():
        assert as_rgb(lane_colours[f][0]) == cluster_colour(int(c))
    for s in seqs:  # each key's frame is in its cluster's lane
        assert lanes[s] == [float(keys[s][1])]
    assert sorted(column(data["/demo/series/keyframe"], "frame")) == seqs
    # the selection plot shows the error selector's own signal: each frame's reconstruction error by the
    # committed keys, in cm, as rebuilt independently from the clip and the keys; the keys sit at no error
    from replay import load_motion
    from replay.data import DEMO_CLIP
    from stream.selection.interpolation import interpolate
    from stream.view.signals import SIGNALS

    assert "/demo/series/score" not in data  # the cosine score is the thesis rule's signal, not this one's
    m = load_motion(DEMO_CLIP)
    joints = ~m.skeleton.end_site
    off = (m.positions - interpolate(m.positions, np.array(seqs)))[:, joints]
    expected = np.sqrt((off**2).sum(axis=2).mean(axis=1)) * 100 * m.metres_per_unit
    error = by_frame(data["/demo/series/error"], "Scalars:scalars")
    assert sorted(error) == list(range(471))
    np.testing.assert_allclose([error[f][0] for f in range(471)], expected, atol=1e-3)
    assert max(error[s][0] for s in seqs) < 1e-3 < max(v[0] for v in error.values())
    assert all(v == [0.0] for v in column(data["/demo/series/keyframe"], "Scalars:scalars"))
    price = column(data["/demo/series/price"], "Scalars:scalars")  # a second at 1% of the body height
    assert len({v[0] for v in price}) == 1 and 1.0 < price[0][0] < 2.5
    from test_selection_plot import titles

    assert titles(path) == [SIGNALS["error"].title]
    # candidates (the demo announces them): a cross where each was announced (every key was one first),
    # the faint ghosts of those pending re-logged at each announcement and verdict
    announced = sorted(column(data["/demo/series/candidate"], "frame"))
    counted = int(re.search(r"candidates (\d+)", run.stderr).group(1))
    assert len(announced) == counted >= len(seqs)
    assert set(column(data["/demo/candidates"], "frame")) >= set(announced)
    assert len(column(data["/demo/series/candidate_ms"], "frame")) == len(announced)
    assert column(data["/demo/series/retracts_per_key"], "Scalars:scalars")[-1][0] >= 0
    lines = column(data["/demo/log"], "TextLog:text")
    assert sorted(int(re.match(r"\['?keyframe (\d+)", str(x)).group(1)) for x in lines) == sorted(seqs)
    ids = np.concatenate(
        [np.asarray(x, dtype=int) for x in column(data["/demo/pose_space/frames"], "Points3D:class_ids")]
    )
    assert ids.min() >= 0 and ids.max() < 8  # valid cluster ids, k = 8
    r = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "verified without error" in (r.stdout + r.stderr)


needs_vulkan = pytest.mark.skipif(
    shutil.which("vulkaninfo") is None and not Path("/usr/share/vulkan/icd.d").is_dir(),
    reason="needs Mesa's Vulkan drivers (installed by .ci/run)",
)


@pytest.mark.slow
@needs_vulkan
def test_the_rerun_cli_screenshots_a_recording(demo, tmp_path):
    """The CLI's own headless screenshot (``rerun --headless --screenshot-to``) exits 0 with a PNG.
    It shoots after a fixed number of frames, maybe before the chunks have arrived: what it drew is
    checked through the viewer's client below."""
    path, _ = demo
    png = tmp_path / "cli.png"
    r = subprocess.run(
        # its own port: on the default one (9876) it would hand the file to a viewer the user has open
        [RERUN, "--headless", "--port", str(free_port()), "--screenshot-to", str(png), "--window-size", "1280x720"]
        + [str(path)],
        capture_output=True,
        text=True,
        timeout=180,
        env=no_display(),
    )
    assert r.returncode == 0 and png.is_file() and png.stat().st_size > 10_000, r.stderr[-2000:]


@pytest.mark.slow
@needs_vulkan
def test_every_view_of_the_demo_has_content_in_a_real_viewer(demo, tmp_path):
    from screenshots import INKED, show, viewer, views_ink

    from stream.view.layout import SERIES_SECONDS

    path, _ = demo
    # the rate is the frames of a batch over the time since the last: none for the monitor's first
    # batch, which holds every frame that came while it was busy at the start (on a busy machine,
    # more than a second of them). A line needs two points in the window the plot shows
    rated = np.array(column(read_rrd(path)["/demo/series/frames_per_s"], "frame"))
    window = SERIES_SECONDS * 120
    with viewer() as client:
        show(client, path, 0)
        early = views_ink(client, tmp_path)
        for frame in (120, 300, 460):
            show(client, path, frame)
            inks = views_ink(client, tmp_path, settle=10.0)
            assert len(inks) == 12, inks
            if ((rated <= frame) & (rated > frame - window)).sum() < 2:
                assert frame < 460, f"no rate logged by frame 460: {rated[:5]}"
                inks.pop("rate, frames/s @ /demo/series")
            empty = {view: share for view, share in inks.items() if share <= INKED}
            assert not empty, f"frame {frame}: empty views {empty}; rates logged from frames {rated[:3]}"
    # the measure sees an empty view: at frame 0 nothing has reached the pose space yet
    assert early["pose space @ /demo/pose_space"] <= INKED < inks["pose space @ /demo/pose_space"]


@pytest.mark.slow
@needs_vulkan
def test_compare_shows_three_performers_and_two_strips(tmp_path):
    from screenshots import INKED, show, viewer, views_ink

    cmp = tmp_path / "cmp.rrd"
    r = subprocess.run(
        [KFM, "compare", str(ROOT / "tests" / "data" / "cmu" / "16_15.amc"), "--rerun", "save", str(cmp)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("LRI keyframes:") and "Cartesian keyframes:" in r.stdout
    lri = [int(x) for x in r.stdout.splitlines()[0].split(":")[1].split("(")[0].split()]
    data = read_rrd(cmp)
    assert {"/lri/performer/skeleton", "/original/performer/skeleton", "/cartesian/performer/skeleton"} <= set(data)
    with viewer() as client:
        show(client, cmp, 300)
        inks = views_ink(client, tmp_path, settle=10.0)
    names = {view.split(" @ ")[0] for view in inks}
    strips = {name.split(":")[0]: name for name in names if "strip" in name}
    assert names - set(strips.values()) == {"LRI keyframes", "original", "Cartesian"}
    assert strips["LRI keyframe strip"].startswith(f"LRI keyframe strip: frames {', '.join(map(str, lri))} (PCA ")
    assert "Cartesian keyframe strip" in strips
    assert len(inks) == 5 and all(share > INKED for share in inks.values()), inks


@pytest.mark.slow
@needs_vulkan
def test_two_performers_get_a_tab_each_with_the_same_layout(tmp_path):
    from screenshots import INKED, show, two_performers, viewer, views_ink

    rrd = tmp_path / "two.rrd"
    two_performers(rrd)
    data = read_rrd(rrd)
    for stream in ("alice", "bob"):
        assert f"/{stream}/performer/bones" in data and f"/{stream}/strip/bones" in data
        assert len(column(data[f"/{stream}/performer/skeleton"], "frame")) > 300
    with viewer() as client:
        show(client, rrd, 300)
        views = client.get_state().views
        inks = views_ink(client, tmp_path, settle=10.0)
    layout = {
        stream: sorted(v.name for v in views if v.origin.startswith(f"/{stream}/")) for stream in ("alice", "bob")
    }
    assert layout["alice"] == layout["bob"] and len(layout["alice"]) == 12, layout
    # the newest stream's tab is the one shown, and every view of it is drawn
    assert len(inks) == 12 and all(" @ /bob/" in view for view in inks) and min(inks.values()) > INKED, inks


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
    import urllib.request

    grpc_port, web_port, mocap_port = free_ports(3)
    mocap = f"tcp://127.0.0.1:{mocap_port}"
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
            f"{grpc_port}:{web_port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=no_display(),
    )
    said = PipeLines(mon.stderr)
    try:
        line = said.line_with("serving rerun+http", 60)
        assert f"serving rerun+http://127.0.0.1:{grpc_port}/proxy" in line
        web = f"http://127.0.0.1:{web_port}/"  # the port given, not 9090 (which a user's own viewer may hold)
        assert f"web viewer at {web}?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy&theme=dark" in line
        deadline = time.monotonic() + 60
        while True:  # the web viewer answers on loopback once its server is up
            try:
                with urllib.request.urlopen(web, timeout=5) as page:
                    assert page.status == 200
                break
            except OSError:
                assert time.monotonic() < deadline, f"no web viewer on {web}"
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
        left = end_serving(mon, grpc_port)
        mon.stdout.close()
        said.join(30)
    assert left == ""  # the viewer server ended with the monitor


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
    # a failure at the end is said, and the sink closed all the same (in bounded time)
    said: list[str] = []
    failing = BackgroundSink(inner, warn=said.append)
    failing.scores("s", np.array([0]), np.array([0.5]))
    failing.close()
    failing.close()
    assert said == ["rerun: the view stopped logging: RuntimeError: the viewer broke"]
    assert not failing._thread.is_alive()


def test_the_view_geometry_bones_strip_ground_and_fading():
    from stream.view.figures import BACKGROUND, GHOST, bone_pairs, bones, fade, ground_point, strip_layout

    parents = np.array([-1, 0, 1, 0])
    pairs = bone_pairs(parents)
    assert pairs.tolist() == [[0, 1], [1, 2], [0, 3]]
    rng = np.random.default_rng(1)
    poses = rng.normal(size=(5, 4, 3))
    segs = bones(poses, pairs)
    assert segs.shape == (5, 3, 2, 3) and np.array_equal(segs[:, 1, 1], poses[:, 2])
    g = ground_point(poses)
    assert np.array_equal(g[:, [0, 2]], poses[:, 0, [0, 2]]) and not g[:, 1].any()
    # the strip: each pose's root ground point at (i * spacing, 0, 0), shapes and heights kept,
    # and where the poses were on the floor does not matter
    strip = strip_layout(poses, 2.0)
    np.testing.assert_allclose(strip[:, 0, [0, 2]], np.stack([np.arange(5) * 2.0, np.zeros(5)], axis=1))
    np.testing.assert_allclose(strip - strip[:, :1], poses - poses[:, :1])
    np.testing.assert_allclose(strip[..., 1], poses[..., 1])
    moved = poses + np.array([3.0, 0.0, -7.0])
    np.testing.assert_allclose(strip_layout(moved, 2.0), strip)
    # fading: the newest ghost at full strength, then darker towards the background, the oldest kept at 20%
    shades = [fade(GHOST, age, 4) for age in range(4)]
    assert shades[0] == GHOST and all(np.sum(a) > np.sum(b) for a, b in zip(shades, shades[1:]))
    assert shades[-1] == tuple(round(b + 0.2 * (c - b)) for c, b in zip(GHOST, BACKGROUND))


@pytest.mark.slow
def test_the_monitor_serves_until_ctrl_c():
    import signal
    import urllib.request

    grpc_port, web_port, mocap_port = free_ports(3)
    args = ["monitor", "--zmq", f"tcp://127.0.0.1:{mocap_port}", "--events", "", "--stats-every", "0"]
    # the URL comes first, then the sources it listens on
    with serving([*args, "--rerun", "serve", f"{grpc_port}:{web_port}"], "listening on", grpc_port) as (mon, said):
        assert f"web viewer at http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy" in said
        r = subprocess.run(
            [KFM, "replay", str(ROOT / "replay" / "data" / "cmu_16_15_mb75.bvh")]
            + ["--zmq", f"tcp://127.0.0.1:{mocap_port}", "--speed", "0"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=30) as page:
            assert page.status == 200  # the stream has ended; the monitor, and its server, go on
        assert mon.poll() is None
        mon.send_signal(signal.SIGINT)
        assert mon.wait(30) == 0
    # (serving checked that the viewer server ended with the monitor)


@pytest.mark.slow
def test_the_demo_keeps_serving_its_recording_until_ctrl_c():
    import signal
    import urllib.request

    grpc_port, web_port = free_ports(2)
    args = ["demo", "--speed", "0", "--rerun", "serve", f"{grpc_port}:{web_port}"]
    # "served until Ctrl-C": the frames are done, and the server goes on
    with serving(args, "served until Ctrl-C", grpc_port) as (demo, said):
        web = re.search(rf"web viewer at (http://127\.0\.0\.1:{web_port}/)", said).group(1)
        with urllib.request.urlopen(web, timeout=30) as page:
            assert page.status == 200
        assert demo.poll() is None
        demo.send_signal(signal.SIGINT)
        assert demo.wait(10) == 0
    # (serving checked that the viewer server ended with the demo)
