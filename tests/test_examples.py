"""Every example runs, as a user would run it, over real loopback sockets where it uses them."""

from __future__ import annotations

import ast
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from conftest import CMU_AMC
from piped import PipeLines
from test_live import Served, free_port

from replay import load_motion
from replay.data import DEMO_CLIP
from replay.playback import Replayer, ZmqSender
from stream.sinks import OscEventsConfig, ZmqEventsConfig
from stream.sources import ZmqConfig

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PY = [sys.executable]


def run(*args, **kw):
    return subprocess.run([*map(str, args)], capture_output=True, text=True, timeout=120, **kw)


@pytest.mark.parametrize("script", sorted(p.name for p in EXAMPLES.glob("*.py")) + ["two_performers.sh"])
def test_help(script):
    cmd = ["bash", EXAMPLES / script] if script.endswith(".sh") else [*PY, EXAMPLES / script]
    r = run(*cmd, "--help")
    assert r.returncode == 0 and r.stdout.strip(), r.stderr
    if script.endswith(".py"):
        tree = ast.parse((EXAMPLES / script).read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body)
    assert script in (EXAMPLES / "README.md").read_text()


def _looping_replay(endpoint: str, stop: threading.Event) -> threading.Thread:
    m = load_motion(DEMO_CLIP)
    sender = ZmqSender(endpoint)

    def go():
        sender.wait_for_subscriber(30)
        Replayer(m, sender, stream="walk", speed=4.0, loop=True).run(stop)
        sender.close(linger=0)  # the test is over: a lingering sender would reconnect to the next test's port

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_subscribe_zmq_needs_only_pyzmq():
    tree = ast.parse((EXAMPLES / "subscribe_zmq.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert imported == {"argparse", "json", "zmq"}
    served = Served([ZmqConfig("tcp://127.0.0.1:0")], [ZmqEventsConfig("tcp://127.0.0.1:0")], until_end=False)
    stop = threading.Event()
    replay = _looping_replay(served.bound["zmq"], stop)
    try:
        r = run(*PY, EXAMPLES / "subscribe_zmq.py", "--endpoint", served.bound["events"], "--count", "3")
    finally:
        stop.set()
        replay.join(30)
        served.stop()
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 3 and all(line.startswith("keyframe.walk: frame ") and "root at (" in line for line in lines)


def test_osc_receiver_gets_keyframes():
    port = free_port(socket.SOCK_DGRAM)
    receiver = subprocess.Popen(
        [*PY, EXAMPLES / "osc_receiver.py", "--port", str(port), "--count", "3"], stdout=subprocess.PIPE, text=True
    )
    said = PipeLines(receiver.stdout)
    try:
        said.line_with("listening for /keyframe", 60)  # bound: datagrams will not be lost
        served = Served([ZmqConfig("tcp://127.0.0.1:0")], [OscEventsConfig(port)], until_end=False)
        stop = threading.Event()
        replay = _looping_replay(served.bound["zmq"], stop)
        receiver.wait(120)
        stop.set()
        replay.join(30)
        served.stop()
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait(30)
    assert receiver.returncode == 0
    head, _, out = said.rest(30).partition("\n")
    assert "listening for /keyframe" in head  # its first line
    lines = out.strip().splitlines()
    assert len(lines) == 3 and all(line.startswith("/keyframe walk: frame ") for line in lines)


@pytest.mark.parametrize("batch", [1, 32])
def test_send_frames_gives_the_monitor_every_frame(batch):
    served = Served([ZmqConfig("tcp://127.0.0.1:0")], config=None)
    r = run(*PY, EXAMPLES / "send_frames.py", DEMO_CLIP, "--endpoint", served.bound["zmq"], "--batch", batch)
    assert r.returncode == 0, r.stderr
    monitor = served.join()
    c = monitor.counts
    assert (c.frames, c.gaps, c.decode_errors, c.ended) == (471, 0, 0, 1) and c.events > 5
    assert r.stdout.strip() == f"sent 471 frames of 'sender' in messages of up to {batch}"


def test_live_in_process():
    r = run(*PY, EXAMPLES / "live_in_process.py", DEMO_CLIP)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[-1].startswith("471 frames, ") and sum(line.startswith("keyframe") for line in lines) > 5


def test_offline_extract():
    r = run(*PY, EXAMPLES / "offline_extract.py", CMU_AMC, "-k", "4")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[1].strip().startswith("lri: keyframes") and lines[2].startswith("cartesian: keyframes")
    assert all("% of height" in line for line in lines[1:])


@pytest.mark.slow
def test_two_performers():
    env = {**os.environ, "KFM": str(Path(sys.executable).parent / "kfm")}
    r = run("bash", EXAMPLES / "two_performers.sh", env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert out.count('"stream": "alice"') == 3 and out.count('"stream": "bob"') == 3
    assert "ended 2" in out and "gaps 0" in out
