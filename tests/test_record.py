"""kfm monitor --record: what arrives, from any source, read back; a new instance is a new file; a
monitor killed with SIGKILL leaves a file that reads (after kfm repair when it has to)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from replay import MocapFormatError, load_motion, read_bvh
from replay.bonemap import bone_map
from replay.data import DEMO_CLIP
from replay.formats.bvh import repair_bvh
from replay.playback import Replayer, VmcSender, ZmqSender
from stream.loop import LoopConfig, ServingThread
from stream.sinks import RecorderConfig
from stream.sources import VmcConfig, ZmqConfig

KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or "kfm"
TIMEOUT = 60.0


@pytest.fixture(scope="module")
def walk():
    return load_motion(DEMO_CLIP)


UNTIL_END = LoopConfig(until_end=True, stats_every=0)


def _read_back(path: Path, names) -> np.ndarray:
    """The recorded joints' positions (T, J, 3), by name."""
    m = read_bvh(path)
    return m.positions[:, [m.skeleton.index(n) for n in names]]


def test_a_vmc_stream_and_a_zmq_stream_are_recorded_as_they_come_and_read_back(walk, tmp_path):
    events: list = []
    serving = ServingThread(
        sources=[ZmqConfig("tcp://127.0.0.1:0"), VmcConfig(0, stream="avatar")],
        sinks=[RecorderConfig(str(tmp_path))],
        loop=UNTIL_END,
        also=events.extend,
    )
    bound = serving.start(TIMEOUT)
    vmc = VmcSender(walk, "127.0.0.1", bound["vmc_port"])
    zmq = ZmqSender(bound["zmq"])
    assert zmq.wait_for_subscriber(TIMEOUT)
    # both at once: the monitor ends (until_end) when every stream it has seen has ended
    avatar = threading.Thread(target=Replayer(walk, vmc, stream="avatar", speed=4.0).run)
    avatar.start()
    Replayer(walk, zmq, stream="walk", speed=4.0).run()
    avatar.join(TIMEOUT)
    zmq.close()
    vmc.close()
    assert serving.join(TIMEOUT), "the monitor did not see both streams end"
    serving.stop()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "avatar.bvh",
        "avatar.keys.jsonl",
        "walk.bvh",
        "walk.keys.jsonl",
    ]
    # ZeroMQ: the file's joints and positions, as sent (float32 on the wire, 6 decimals in the file)
    np.testing.assert_allclose(_read_back(tmp_path / "walk.bvh", walk.skeleton.names), walk.positions, atol=2e-4)
    # VMC: the humanoid bones, in metres, as the monitor rebuilt them (float32 local transforms, and each
    # joint's position relative to its parent's written to 6 decimals: 10 um at the end of a chain)
    pairs = bone_map(walk.skeleton.names, walk.skeleton.parents)
    expected = walk.positions[:, [j for _, j in pairs]] * walk.metres_per_unit
    np.testing.assert_allclose(_read_back(tmp_path / "avatar.bvh", [b for b, _ in pairs]), expected, atol=1e-5)
    for stream in ("walk", "avatar"):
        keys = [json.loads(x) for x in (tmp_path / f"{stream}.keys.jsonl").read_text().splitlines()]
        sent = [e.to_json() for e in events if e.stream == stream]
        assert keys == sent and len(keys) >= 5


def test_a_new_instance_of_a_stream_starts_a_new_file_and_nothing_is_overwritten(walk, tmp_path):
    serving = ServingThread(
        sources=[ZmqConfig("tcp://127.0.0.1:0")], sinks=[RecorderConfig(str(tmp_path))], loop=LoopConfig(stats_every=0)
    )
    bound = serving.start(TIMEOUT)
    for n in (1, 2):
        sender = ZmqSender(bound["zmq"])
        assert sender.wait_for_subscriber(TIMEOUT)
        Replayer(walk.frames(slice(0, 120)), sender, stream="walk", speed=0).run()
        sender.close()
        # each replay is its own connection: wait for this one's end before the next starts, or the
        # next instance's skeleton may overtake this one's last frames (which then belong to no one)
        assert serving.wait_until(lambda m: m.counts.ended == n, TIMEOUT)
    serving.stop()
    assert sorted(p.name for p in tmp_path.glob("*.bvh")) == ["walk-2.bvh", "walk.bvh"]
    for name in ("walk.bvh", "walk-2.bvh"):
        assert read_bvh(tmp_path / name).n_frames == 120


def _lines(pipe):
    """A child's ``pipe`` read line by line on a thread: ``wait(text)`` returns the first line
    holding ``text`` within the test's timeout (AssertionError otherwise)."""
    import queue

    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in iter(pipe.readline, "")], daemon=True).start()

    def wait(text: str) -> str:
        deadline = time.monotonic() + TIMEOUT
        while True:
            line = lines.get(timeout=max(deadline - time.monotonic(), 0.001))
            if text in line:
                return line

    return wait


@pytest.mark.slow
def test_after_sigkill_the_recording_reads_and_lost_at_most_its_last_second(walk, tmp_path):
    monitor = subprocess.Popen(
        [KFM, "monitor", "--zmq", "127.0.0.1:0", "--events", "", "--record", str(tmp_path), "--stats-every", "0"]
        + ["--print-events"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    replay = None
    path = tmp_path / "walk.bvh"
    try:
        said, printed = _lines(monitor.stderr), _lines(monitor.stdout)
        endpoint = said("listening").split("zmq ")[1].split(",")[0].strip()  # the port the kernel gave it
        replay = subprocess.Popen(
            [KFM, "replay", str(DEMO_CLIP), "--zmq", endpoint, "--loop", "--stream", "walk"],
            stderr=subprocess.DEVNULL,
        )
        printed('"stream": "walk"')  # its first key: the take is open
        assert path.exists()
        started = time.monotonic()
        time.sleep(3.5)  # the stream runs: that is what is being recorded, not a synchronisation
        monitor.send_signal(signal.SIGKILL)
        elapsed = time.monotonic() - started
        monitor.wait(TIMEOUT)
    finally:
        monitor.kill()
        monitor.stderr.close()
        monitor.stdout.close()
        if replay is not None:
            replay.kill()
            replay.wait(TIMEOUT)
    try:
        m = read_bvh(path)
    except MocapFormatError:  # killed between the frames and their count: kfm repair
        r = subprocess.run([KFM, "repair", str(path)], capture_output=True, text=True, timeout=TIMEOUT)
        assert r.returncode == 0, r.stderr
        m = read_bvh(path)
    # at most the last second (and what was sent before the file existed) is missing
    assert m.n_frames >= (elapsed - 1.0 - 0.5) * walk.fps, (m.n_frames, elapsed)
    frames = walk.positions[np.arange(m.n_frames) % walk.n_frames]
    np.testing.assert_allclose(_read_back(path, walk.skeleton.names), frames, atol=2e-4)


def test_repair_sets_the_count_to_the_whole_lines_and_cuts_a_partial_one(walk, tmp_path):
    path = tmp_path / "cut.bvh"
    serving = ServingThread(
        sources=[ZmqConfig("tcp://127.0.0.1:0")], sinks=[RecorderConfig(str(tmp_path))], loop=UNTIL_END
    )
    bound = serving.start(TIMEOUT)
    sender = ZmqSender(bound["zmq"])
    assert sender.wait_for_subscriber(TIMEOUT)
    Replayer(walk.frames(slice(0, 50)), sender, stream="cut", speed=0).run()
    sender.close()
    assert serving.join(TIMEOUT)
    serving.stop()
    data = path.read_bytes()
    path.write_bytes(data.replace(b"Frames: 50 ", b"Frames: 12 ") + b"0.1 0.2")  # count behind, a torn line
    with pytest.raises(MocapFormatError):
        read_bvh(path)
    assert repair_bvh(path) == (12, 50)
    assert read_bvh(path).n_frames == 50
    r = subprocess.run([KFM, "repair", str(tmp_path / "missing.bvh")], capture_output=True, text=True, timeout=TIMEOUT)
    assert r.returncode == 2 and r.stderr.startswith("kfm: error: ") and "missing.bvh" in r.stderr
    os.remove(path)


def test_joint_names_a_bvh_cannot_hold_are_made_tokens(tmp_path):
    from replay.skeleton import Skeleton
    from replay.wire import SkeletonMessage
    from stream.sinks.recorder import Recorder

    skeleton = Skeleton(
        ("left hip", "left_hip", "{x}"),
        np.array([-1, 0, 1]),
        np.array([[0.0, 0, 0], [0, 1, 0], [0, 1, 0]]),
        ((), (), ()),
        np.array([False, False, True]),
    )
    recorder = Recorder(tmp_path)
    recorder.skeleton(SkeletonMessage("odd names", 1, 7, 30.0, "m", 1.0, skeleton))
    positions = np.array([[[0.0, 0, 0], [0, 1, 0], [0, 2, 0]]] * 3, dtype=np.float32)
    recorder.frames("odd names", np.arange(3), positions)
    recorder.close()
    m = read_bvh(tmp_path / "odd_names.bvh")
    assert m.skeleton.names[:3] == ("left_hip", "left_hip_1", "_x_") and m.n_frames == 3
    np.testing.assert_allclose(m.positions[:, :3], positions, atol=1e-6)


def test_export_gltf_writes_each_ended_stream_keyed_beside_its_bvh(walk, tmp_path):
    events: list = []
    serving = ServingThread(
        sources=[ZmqConfig("tcp://127.0.0.1:0")],
        sinks=[RecorderConfig(str(tmp_path), export_gltf=True)],
        loop=UNTIL_END,
        also=events.extend,
    )
    bound = serving.start(TIMEOUT)
    sender = ZmqSender(bound["zmq"])
    assert sender.wait_for_subscriber(TIMEOUT)
    Replayer(walk, sender, stream="walk", speed=0).run()
    sender.close()
    assert serving.join(TIMEOUT)
    serving.stop()
    data = (tmp_path / "walk.glb").read_bytes()
    n, _ = struct.unpack_from("<I4s", data, 12)
    doc = json.loads(data[20 : 20 + n])
    times = doc["accessors"][doc["animations"][0]["samplers"][0]["input"]]
    keys = sorted({e.seq for e in events})
    assert times["count"] == len(keys) >= 5
    assert times["min"][0] == pytest.approx(keys[0] / walk.fps) and times["max"][0] == pytest.approx(
        keys[-1] / walk.fps
    )
