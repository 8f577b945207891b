"""The Blender live link in Blender itself (bpy, ``make blender``): the shipped clip replayed at its
own rate into a monitor that serves events over TCP, and the add-on, installed from its zip by
Blender's installer, keying what it hears. Its keys sit at the monitor's committed keys, the
keyed bones' heads at the source frames' joints, no candidate is left as a marker, and a
character armature bound by bone names is keyed the same way. The socket side and the bundle are
tested without Blender too."""

from __future__ import annotations

import ast
import json
import select
import socket
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_export import BLENDER_PYTHON, needs_blender

from replay import load_motion
from replay.bonemap import map_skeleton
from replay.data import DEMO_CLIP
from replay.playback import Replayer, ZmqSender
from stream.blender import bundle
from stream.blender.link import Link
from stream.live.config import CandidateConfig, ProcessorConfig
from stream.live.events import KeyframeEvent
from stream.loop import LoopConfig, ServingThread
from stream.sinks import TcpEventsConfig
from stream.sources import ZmqConfig

TIMEOUT = 120.0
#: Mixamo's names for the humanoid bones a character armature here is renamed to
MIXAMO = {
    "Hips": "Hips", "Spine": "Spine", "Chest": "Spine1", "UpperChest": "Spine2", "Neck": "Neck", "Head": "Head",
    **{f"{s}{a}": f"{s}{b}" for s in ("Left", "Right") for a, b in (
        ("Shoulder", "Shoulder"), ("UpperArm", "Arm"), ("LowerArm", "ForeArm"), ("Hand", "Hand"),
        ("UpperLeg", "UpLeg"), ("LowerLeg", "Leg"), ("Foot", "Foot"), ("Toes", "ToeBase"))},
}  # fmt: skip


def test_the_zip_holds_one_folder_of_standard_library_modules(tmp_path):
    path = bundle.build(tmp_path / "kfm_live_link.zip")
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        sources = {n: z.read(n).decode() for n in names}
    assert sorted(names) == sorted(f"kfm_live_link/{n}" for n in bundle.FILES)
    allowed = set(sys.stdlib_module_names) | {"bpy", "mathutils"}
    for name, text in sources.items():
        tree = ast.parse(text)
        imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level == 0}
        assert imported <= allowed | {"replay"}, (name, imported - allowed)
        from_replay = {
            a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "replay" for a in n.names
        }
        assert from_replay <= {"bonenames"}, name  # the names alone: in the zip, beside the add-on
    assert "bl_info" in sources["kfm_live_link/__init__.py"]


def _server(lines: list[bytes]):
    listener = socket.create_server(("127.0.0.1", 0))

    def serve():
        conn, _ = listener.accept()
        with conn:
            for line in lines:
                conn.sendall(line)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return listener, thread


def test_the_link_counts_what_is_not_a_line_it_knows_and_says_when_the_monitor_goes():
    good = {"type": "end", "stream": "walk", "instance": 1}
    lines = [
        b"not json\n",
        b"[1,2]\n",
        b'{"type":"frame","stream":"walk"}\n',
        b'{"type":"end"}\n',
        b"[" * 100_000 + b"\n",
    ]
    listener, thread = _server([*lines, json.dumps(good).encode(), b"\n"])  # the last line in two writes
    with listener:
        link = Link("127.0.0.1", listener.getsockname()[1])
        got = []
        deadline = time.monotonic() + 30
        while link.alive or link.queued:
            assert time.monotonic() < deadline
            link.wait(1.0)
            got += link.take()
    assert [doc for _, doc in got] == [good] and link.bad == 5 and link.lines == 1
    assert link.status.endswith("closed the connection")


def test_the_link_says_there_is_no_monitor_and_ends():
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]  # closed: nothing listens there now
    link = Link("127.0.0.1", port)
    assert link.wait(30.0) and not link.take()
    link.stop()
    assert not link.alive and "no monitor at 127.0.0.1" in link.status and "--events-tcp" in link.status


def _live(spec: dict, tmp_path: Path, frames: int | None = None) -> tuple[dict, list[KeyframeEvent], list]:
    """Replay the clip at its rate (looped to ``frames`` if given) into a monitor (candidates on)
    and the add-on in Blender; what Blender reports, the monitor's committed keys and all its events."""
    clip = load_motion(DEMO_CLIP)
    events: list = []

    serving = ServingThread(
        ProcessorConfig(candidates=CandidateConfig()),
        [ZmqConfig("tcp://127.0.0.1:0")],
        [TcpEventsConfig(0)],
        loop=LoopConfig(until_end=True, stats_every=0),
        also=events.extend,
    )
    bound = serving.start(60.0)
    (tap,) = [t for t in serving.roles.taps if hasattr(t, "listener")]
    timeout = TIMEOUT + (frames or 0) / clip.fps
    spec = {"zip": str(bundle.build(tmp_path / "kfm_live_link.zip")), "port": tap.port, "timeout": timeout, **spec}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    env = {"BLENDER_USER_RESOURCES": str(tmp_path / "blender"), "PATH": "/usr/bin:/bin"}
    blender = subprocess.Popen(
        [str(BLENDER_PYTHON), str(Path(__file__).with_name("blender_link_check.py")), str(tmp_path / "spec.json")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + TIMEOUT  # Blender has connected when a connection waits to be taken
        while not select.select([tap.listener], [], [], 1.0)[0]:
            if blender.poll() is not None:  # it ended without connecting: what it said
                raise AssertionError(blender.communicate()[1][-3000:])
            assert time.monotonic() < deadline, "Blender did not connect"
        sender = ZmqSender(bound["zmq"])
        assert sender.wait_for_subscriber(60.0)
        Replayer(clip, sender, stream="walk", speed=1.0, rotations=True, loop=frames is not None, frames=frames).run()
        sender.close()
        assert serving.join(TIMEOUT), "the monitor did not see the stream end"
        out, err = blender.communicate(timeout=TIMEOUT)
    finally:
        serving.stop()
        if blender.poll() is None:
            blender.kill()
            blender.communicate()
    assert blender.returncode == 0, err[-3000:]
    report = json.loads(next(x for x in out.splitlines() if x.startswith("KFM-REPORT "))[len("KFM-REPORT ") :])
    keys = [e for e in events if isinstance(e, KeyframeEvent)]
    return report, keys, events


def _check_keys(report: dict, keys: list[KeyframeEvent], stream: str = "walk") -> float:
    """The rig's keys at the committed keys' frames, its heads at their joints; the largest error
    as a fraction of body height."""
    clip = load_motion(DEMO_CLIP)
    rig = report["rigs"][stream]
    assert rig["curves"] >= 4 * len(rig["joints"])  # a quaternion's curves per bone, made once: the fast path
    assert report["fps"] == clip.fps
    assert rig["frames"] == [report["frame_start"] + k.time * report["fps"] for k in keys]
    assert rig["frames"] == [report["frame_start"] + k.seq for k in keys]  # a 120 Hz scene: whole frames
    p = clip.positions * clip.metres_per_unit
    height = float(np.ptp(p[0], axis=0).max())
    worst = 0.0
    for key, heads in zip(keys, rig["heads"], strict=True):
        for name, j in rig["joints"].items():
            x, y, z = p[key.seq, j]
            worst = max(worst, float(np.linalg.norm(np.subtract(heads[name], (x, -z, y)))) / height)
    assert worst < 1e-3, worst
    return worst


@needs_blender
@pytest.mark.slow
def test_blender_keys_every_committed_key_as_it_comes_and_no_candidate_stays(tmp_path):
    report, keys, events = _live({}, tmp_path)
    assert report["errors"] == 0 and report["streams"]["walk"].endswith("(ended)"), report
    assert len(keys) > 5 and sum(e.to_json().get("type") == "candidate" for e in events) > 0
    worst = _check_keys(report, keys)
    assert report["markers"] == []  # confirmed ones were replaced by their keys, retracted ones removed
    assert report["panel"] == ["walk"]  # the panel lists the stream, to bind an armature to
    assert "walk" in report["rigs"] and report["rigs"]["walk"]["object"] == "walk"
    assert report["after_disconnect"].startswith("disconnected")
    # made (the key frame's arrival and the monitor's latency) to keyed, on the machine's one
    # monotonic clock (perf_counter in both processes)
    made = {k.seq: k.arrival + k.latency_ms / 1e3 for k in keys}
    delays = [t - made[seq] for _, seq, t in report["applied"]]
    print(f"{len(keys)} keys, worst head {worst:.2e} of height, publication to key p50/p99 "
          f"{np.percentile(delays, 50) * 1e3:.2f}/{np.percentile(delays, 99) * 1e3:.2f} ms")  # fmt: skip
    assert len(delays) == len(keys) and min(delays) > 0


@needs_blender
@pytest.mark.slow
def test_a_character_armature_bound_by_bone_names_is_keyed_the_same_way(tmp_path):
    clip = load_motion(DEMO_CLIP)
    bones = map_skeleton(clip.skeleton).pairs
    rename = {clip.skeleton.names[j]: f"mixamorig:{MIXAMO.get(bone, bone)}" for bone, j in bones}
    bind = {"walk": {"bvh": str(DEMO_CLIP), "scale": clip.metres_per_unit, "rename": rename, "root_bone": "Root"}}
    report, keys, _ = _live({"bind": bind}, tmp_path)
    assert report["errors"] == 0, report
    rig = report["rigs"]["walk"]
    assert rig["object"] == "character for walk" and report["streams"]["walk"].startswith("bound to character")
    assert {f"mixamorig:{MIXAMO.get(b, b)}" for b, _ in bones} <= set(rig["joints"])  # found by the humanoid map
    assert "Root" not in rig["joints"]  # the character's own root: not a joint, the hips below it placed
    _check_keys(report, keys)
