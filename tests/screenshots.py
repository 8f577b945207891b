"""Screenshots of recordings in a real headless Rerun viewer, and how much each view shows.

Used by the viewer tests and by ``make screenshots``, which writes the pictures in ``docs/img/``
(the README shows them)::

    python tests/screenshots.py OUT_DIR      # demo at three frames, compare, two performers

The viewer is Rerun's own (``rerun.experimental.ViewerClient.spawn(headless=True)``, Mesa's
software Vulkan): the recording is opened, the time set and paused, and the whole window or one
view at a time saved as PNG. :func:`ink` is the share of a picture's pixels that are drawn
content (coloured, or bright like the live skeleton and text) rather than the dark background
and the dim floor grid: an empty view measures 0.
"""

from __future__ import annotations

import base64
import re
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from stream.live.config import CandidateConfig, ModelConfig
from stream.live.selector import params_of

ROOT = Path(__file__).resolve().parents[1]
KFM = str(Path(sys.executable).parent / "kfm")
#: A view shows something when more than this share of its pixels is ink (an empty view: 0).
INKED = 0.003


def ink(png: Path | str) -> float:
    """Share of pixels that are content: saturated (max - min channel > 50) or bright (> 170)."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=int)
    return float((((rgb.max(axis=2) - rgb.min(axis=2)) > 50) | (rgb.max(axis=2) > 170)).mean())


@contextmanager
def viewer():
    """A headless Rerun viewer on a free port bound to 127.0.0.1 (``ViewerClient.spawn`` would listen
    on every interface), and a client of it; the viewer's process group ended on exit."""
    import os
    import signal

    import rerun.experimental as rx

    from stream.view.viewer import _wait_listening, viewer_executable

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["--headless", "--bind", "127.0.0.1", "--port", str(port), "--hide-welcome-screen", "--memory-limit", "75%"]
    server = subprocess.Popen(
        [viewer_executable(), *args],
        env={**os.environ, "RERUN_APP_ONLY": "true"},  # as the SDK spawns it: no analytics prompt
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the rerun script runs the viewer binary as its child: one group to end
    )
    try:
        _wait_listening("127.0.0.1", port, 60.0, server)
        yield rx.ViewerClient(f"rerun+http://127.0.0.1:{port}/proxy")
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait(10)


def show(client, rrd: Path | str, frame: int, settle: float = 20.0) -> None:
    """Open ``rrd`` (if it is not the active recording yet), go to ``frame`` and wait until the
    whole window has content (the viewer fetches chunks for about a second after opening)."""
    state = client.get_state()
    if not state.recordings:
        client.open(str(rrd))
    client.set_time("frame", sequence=frame, play_state="paused")
    deadline = time.monotonic() + settle
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "settle.png"
        last = -1.0
        while time.monotonic() < deadline:
            client.save_screenshot(str(shot))  # blocks until painted
            now = ink(shot)
            if now > INKED and abs(now - last) < 1e-4:  # drawn, and the same twice in a row
                return
            last = now
        raise TimeoutError(f"{rrd}: the viewer drew nothing at frame {frame} within {settle:g} s")


def views_ink(client, folder: Path, settle: float = 0.0) -> dict[str, float]:
    """Each view on screen: its :func:`ink`, by ``"name @ origin"``, from a screenshot of that view
    alone. Views in a tab that is not the active one are not on screen (the viewer says not found).
    ``settle``: for up to this many seconds, a view that measures empty is shot again (the viewer may
    still be fetching its chunks when the window as a whole has stopped changing)."""
    shots = {}
    for n, view in enumerate(client.get_state().views):
        png = folder / f"view{n}.png"
        try:
            client.save_screenshot(str(png), view.view_id)
        except ConnectionError as e:
            if "not found" in str(e):
                continue
            raise
        shots[f"{view.name} @ {view.origin}"] = (view.view_id, png)
    out = {name: ink(png) for name, (_, png) in shots.items()}
    deadline = time.monotonic() + settle
    while time.monotonic() < deadline and (empty := [name for name, share in out.items() if share <= INKED]):
        for name in empty:
            view_id, png = shots[name]
            client.save_screenshot(str(png), view_id)  # blocks until painted
            out[name] = ink(png)
    return out


def save_small(src: Path, dst: Path, width: int = 1600) -> None:
    """``src`` scaled to ``width`` and reduced to a 256-colour palette, for the docs."""
    from PIL import Image

    image = Image.open(src).convert("RGB")
    image = image.resize((width, round(image.height * width / image.width)), Image.Resampling.LANCZOS)
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(dst, optimize=True)


def recordings(folder: Path) -> dict[str, Path]:
    """The demo, the comparison of a shipped clip, and two performers into one monitor, saved in
    ``folder``: name -> .rrd."""
    demo, cmp, two = folder / "demo.rrd", folder / "compare.rrd", folder / "two.rrd"
    run = {"check": True, "capture_output": True, "timeout": 300}
    subprocess.run([KFM, "demo", "--rerun", "save", str(demo)], **run)
    clip = ROOT / "tests" / "data" / "cmu" / "16_15.amc"
    subprocess.run([KFM, "compare", str(clip), "--rerun", "save", str(cmp)], **run)
    two_performers(two)
    return {"demo": demo, "compare": cmp, "two": two}


@contextmanager
def saving_monitor(path: Path, config):
    """A monitor serving in this process (``config``, ZeroMQ in on a free port) whose Rerun sink
    saves to ``path``: yields (the serving thread, its bound endpoints); on leaving, once every
    stream it has seen has ended, the recording is complete."""
    import rerun as rr

    from stream.loop import LoopConfig, ServingThread
    from stream.sources import ZmqConfig
    from stream.view.background import BackgroundSink
    from stream.view.sink import RerunSink
    from stream.view.viewer import close_recording

    rec = rr.RecordingStream("kfm")
    rec.save(str(path))
    sink = BackgroundSink(RerunSink(rec, config))
    serving = ServingThread(
        config, [ZmqConfig("tcp://127.0.0.1:0")], loop=LoopConfig(until_end=True, stats_every=0), view=sink
    )
    yield serving, serving.start(60.0)
    assert serving.join(120.0), "the monitor did not see every stream end"
    serving.stop()
    sink.flush()
    sink.send_blueprint()
    sink.close()
    assert close_recording(rec, 30.0)


def two_performers(path: Path) -> None:
    """Two replays into one monitor whose Rerun sink saves to ``path``: the demo walk as ``alice``
    and, as ``bob``, a Bandai Namco kick from the shared set (in a bare clone, the shipped CMU
    trial, which is the demo's walk in another format)."""
    import threading

    from conftest import DATA

    from replay import load_motion
    from replay.data import DEMO_CLIP
    from replay.playback import Replayer, ZmqSender
    from stream.live.processor import ProcessorConfig

    kick = DATA / "bvh" / "bandai_1_kick_normal_001.bvh"
    bob = kick if kick.is_file() else ROOT / "tests" / "data" / "cmu" / "16_15.amc"
    clips = {"alice": load_motion(DEMO_CLIP), "bob": load_motion(bob)}
    with saving_monitor(path, ProcessorConfig(candidates=CandidateConfig())) as (serving, bound):
        senders = {name: ZmqSender(bound["zmq"]) for name in clips}
        for sender in senders.values():
            assert sender.wait_for_subscriber(60.0)
        threads = [
            threading.Thread(target=Replayer(clips[name], senders[name], stream=name, speed=8.0).run) for name in clips
        ]
        # bob starts once the monitor has alice, so bob is the newer stream, whose tab the view shows
        threads[0].start()
        deadline = time.monotonic() + 60.0
        while "alice" not in serving.monitor.streams:
            assert time.monotonic() < deadline, "the monitor never saw alice"
            time.sleep(0.01)
        threads[1].start()
        for t in threads:
            t.join(120.0)
        for sender in senders.values():
            sender.close()


def performance(clip: Path, path: Path, clusters: int = 8, speed: float = 8.0, selector: str = "error") -> None:
    """One clip replayed into a monitor (``selector``) whose Rerun sink saves to ``path`` (stream ``performer``)."""
    from replay import load_motion
    from replay.playback import Replayer, ZmqSender
    from stream.live.processor import ProcessorConfig

    with saving_monitor(
        path, ProcessorConfig(model=ModelConfig(k=clusters), candidates=CandidateConfig(), selector=params_of(selector))
    ) as (_, bound):
        sender = ZmqSender(bound["zmq"])
        assert sender.wait_for_subscriber(60.0)
        Replayer(load_motion(clip), sender, stream="performer", speed=speed).run()
        sender.close()


def coverage(png: Path | str) -> float:
    """The share of a view's area that its drawn pixels (:func:`ink`'s) spread over: the box from
    the 5th to the 95th percentile of their rows and of their columns, so that a few stray points
    do not count as filling the view, nor a few pixels in a corner however bright they are."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=int)
    drawn = ((rgb.max(axis=2) - rgb.min(axis=2)) > 50) | (rgb.max(axis=2) > 170)
    rows, cols = np.nonzero(drawn)
    if len(rows) < 20:
        return 0.0
    (r0, r1), (c0, c1) = np.percentile(rows, [5, 95]), np.percentile(cols, [5, 95])
    return float((r1 - r0 + 1) * (c1 - c0 + 1) / drawn.size)


def view_shot(client, folder: Path, name: str) -> Path:
    """A screenshot of the view called ``name`` on screen."""
    view = next(v for v in client.get_state().views if v.name == name)
    png = folder / f"{name.replace(' ', '_')}.png"
    client.save_screenshot(str(png), view.view_id)
    return png


#: Performances whose pose space docs/view.md shows: file -> (clip, clusters, frame); the dance and
#: the long clip are in the shared set.
POSE_SPACES = {
    "pose_space_walk.png": ("walk", 8, 300),
    "pose_space_dance.png": ("bandai_1_dance-short_normal_001.bvh", 8, 900),
    "pose_space_long.png": ("cmu_13_29.bvh", 16, 3000),
}


def pose_spaces(out: Path, folder: Path) -> None:
    """The pose-space panel of each of :data:`POSE_SPACES` (those whose clip is here), with its
    :func:`coverage`."""
    from conftest import DATA

    from replay.data import DEMO_CLIP

    for name, (clip, clusters, frame) in POSE_SPACES.items():
        path = DEMO_CLIP if clip == "walk" else DATA / "bvh" / clip
        if not path.is_file():
            print(f"{out / name}: skipped, {path} is not here")
            continue
        rrd = folder / f"{name}.rrd"
        performance(path, rrd, clusters=clusters)
        with viewer() as client:
            show(client, rrd, frame)
            png = view_shot(client, folder, "pose space")
        png.replace(out / name)
        print(f"{out / name}: the drawn points spread over {coverage(out / name):.0%} of the panel")


#: Where the performer view is in the web viewer's page, as shares of its (width, height): left, top,
#: right, bottom (the blueprint puts it at the top left; its title bar and the page's header are left out).
PERFORMER_IN_PAGE = (0.01, 0.12, 0.58, 0.72)


@contextmanager
def serving_demo():
    """``kfm demo --speed 0 --rerun serve GRPC:WEB`` on two free loopback ports, from when its frames are
    done (it serves until Ctrl-C): yields (the web viewer URL it printed, all it said). Ctrl-C on leaving,
    which must end it, exit 0."""
    import signal

    from test_viewer import free_ports, serving

    grpc, web = free_ports(2)
    args = ["demo", "--speed", "0", "--rerun", "serve", f"{grpc}:{web}"]
    with serving(args, "served until Ctrl-C", grpc) as (demo, said):  # however the caller leaves: no server left
        yield re.search(r"web viewer at (\S+)", said).group(1), said
        demo.send_signal(signal.SIGINT)
        assert demo.wait(30) == 0, demo.stderr.read()


#: The web viewer's recording as .rrd bytes, base64 (its WebHandle, which the page keeps as window._handle);
#: null while it has none (save_recording throws).
RECORDING_JS = """(() => {
  let bytes;
  try { bytes = window._handle.save_recording(); } catch (e) { return null; }
  let text = "";
  for (let i = 0; i < bytes.length; i += 32768) text += String.fromCharCode.apply(null, bytes.subarray(i, i + 32768));
  return btoa(text);
})()"""


def served_counts(rrd: Path | str, stream: str = "demo") -> tuple[int, int]:
    """How many frames of ``<stream>/performer`` and keyframe lines of ``<stream>/log`` a recording
    holds ((0, 0) in a file with no recording)."""
    from rerun.chunk import RrdReader

    reader, frames, keys = RrdReader(str(rrd)), set(), 0
    if not reader.recordings():
        return 0, 0
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        if chunk.entity_path == f"/{stream}/performer":
            frames.update(chunk.to_record_batch().column("frame").to_pylist())
        elif chunk.entity_path == f"/{stream}/log":
            keys += chunk.to_record_batch().num_rows
    return len(frames), keys


def web_viewer_shot(url: str, folder: Path, frames: int, keys: int, timeout: float = 240.0) -> tuple[Path, Path, Path]:
    """Open ``url`` in headless Chromium (tests/browser.py) and wait, each within ``timeout`` seconds, for
    the web viewer to start, for the recording it holds to have all ``frames`` performer frames and
    ``keys`` keyframe lines (:func:`served_counts`), and for the performer view to be drawn. Returns (a
    screenshot taken once the page had loaded, before the viewer drew: the control; the screenshot; the
    viewer's recording saved as .rrd)."""
    from browser import Chromium

    loading, shot, rrd = folder / "web_loading.png", folder / "web_viewer.png", folder / "web_viewer.rrd"
    with Chromium() as browser:
        page = browser.open(url)
        browser.wait_event(lambda e: e.get("method") == "Page.loadEventFired", timeout)
        page.screenshot(loading)
        page.wait_console("App started.", timeout)
        deadline = time.monotonic() + timeout
        while True:  # the recording arrives over gRPC in chunks
            data = page.evaluate(RECORDING_JS)
            if data is not None:
                rrd.write_bytes(base64.b64decode(data))
            have = (0, 0) if data is None else served_counts(rrd)
            if have[0] >= frames and have[1] >= keys:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"{url}: the web viewer holds (frames, keys) {have} of {(frames, keys)} after {timeout:g} s"
                )
            time.sleep(0.5)
        while True:  # then the software renderer draws it
            page.screenshot(shot)
            if performer_ink(shot) > INKED:
                return loading, shot, rrd
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url}: the performer view drew nothing within {timeout:g} s ({shot})")


def performer_ink(png: Path | str) -> float:
    """:func:`ink` of the web viewer's performer view (:data:`PERFORMER_IN_PAGE`) in a page screenshot."""
    from PIL import Image

    image = Image.open(png)
    w, h = image.size
    left, top, right, bottom = PERFORMER_IN_PAGE
    with tempfile.TemporaryDirectory() as tmp:
        crop = Path(tmp) / "performer.png"
        image.crop((round(left * w), round(top * h), round(right * w), round(bottom * h))).save(crop)
        return ink(crop)


#: The pictures in docs/img: file -> (recording, frame).
PICTURES = {
    "demo_120.png": ("demo", 120),
    "demo_300.png": ("demo", 300),
    "demo_460.png": ("demo", 460),
    "compare.png": ("compare", 300),
    "two_performers.png": ("two", 300),
}


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        made = recordings(folder)
        for name, (which, frame) in PICTURES.items():
            with viewer() as client:
                show(client, made[which], frame)
                shot = folder / name
                client.save_screenshot(str(shot))
                inks = views_ink(client, folder)
            save_small(shot, out / name)
            empty = [v for v, share in inks.items() if share <= INKED]
            print(f"{out / name}: {len(inks)} views, " + ("all drawn" if not empty else f"EMPTY: {empty}"))
        pose_spaces(out, folder)
        with serving_demo() as (url, said):
            frames, keys = (
                int(re.search(r"frames (\d+),", said).group(1)),
                int(re.search(r"(\d+) keyframes", said).group(1)),
            )
            _, shot, _ = web_viewer_shot(url, folder, frames, keys)
        save_small(shot, out / "web_viewer.png")
        print(f"{out / 'web_viewer.png'}: the web viewer in Chromium, performer view ink {performer_ink(shot):.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "img")
