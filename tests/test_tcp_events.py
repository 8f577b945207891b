"""Events over TCP as JSON lines (``kfm monitor --events-tcp``): what a standard-library client reads,
a client that comes late, a skeleton that changes, several clients, one that never reads and one
that goes away, none of which slows the monitor. Real sockets on loopback; every read has a timeout."""

from __future__ import annotations

import ast
import json
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from piped import PipeLines

from replay import load_motion, wire
from replay.data import DEMO_CLIP
from stream.live.events import KeyframeEvent
from stream.live.monitor import Monitor
from stream.live.ports import EventSink, FrameTap
from stream.roles import Roles
from stream.sinks import TcpEventsConfig

TIMEOUT = 30.0
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def walk():
    return load_motion(DEMO_CLIP)


def _items(walk, stream="walk", instance=3, frames=None):
    header = wire.skeleton_header(stream, instance, walk.skeleton, walk.fps, walk.unit, walk.metres_per_unit, True)
    skeleton = wire.decode_zmq(wire.encode_skeleton(header))
    n = walk.n_frames if frames is None else frames
    p, q = walk.positions.astype(np.float32), walk.rotations.astype(np.float32)
    out = [(skeleton, 0.0)]
    out += [
        (wire.FrameMessage(stream, instance, k, k / walk.fps, header["skeleton_id"], p[k], q[k]), 0.0) for k in range(n)
    ]
    return out + [(wire.EndMessage(stream, instance, n - 1), 0.0)]


class Reader:
    """A client: a socket and the lines read so far."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT)
        self.buffer = b""

    def lines(self, until, deadline: float = TIMEOUT) -> list[dict]:
        out: list[dict] = []
        end = time.monotonic() + deadline
        while not until(out):
            assert time.monotonic() < end, f"timed out after {len(out)} lines"
            *done, self.buffer = (self.buffer + self.sock.recv(1 << 16)).split(b"\n")
            out += [json.loads(x) for x in done]
        return out

    def close(self) -> None:
        self.sock.close()


def _feed(monitor, tap, items):
    """Hand the items to the monitor in runs, and its output to the tap, as the loop does (the tap
    takes its new connections as it is handed them)."""
    events = []
    roles = Roles(taps=(tap,))
    for k in range(0, len(items), 50):
        out = monitor.handle(items[k : k + 50])
        roles.deliver(out)
        events += out.events
    return events


def test_a_client_reads_the_skeleton_then_every_event_as_the_zeromq_sink_gives_it(walk):
    tap = TcpEventsConfig(0).open(None, print)
    assert isinstance(tap, FrameTap) and not isinstance(tap, EventSink)
    assert tap.address.startswith("tcp://127.0.0.1:")
    client = Reader(tap.port)
    try:
        monitor = Monitor()
        monitor.handle([])  # nothing yet: the client is taken at the monitor's next input
        events = _feed(monitor, tap, _items(walk))
        got = client.lines(lambda out: out and out[-1]["type"] == "end")
    finally:
        client.close()
        tap.close()
        tap.close()
    skeleton = got[0]
    assert (
        skeleton["type"] == "skeleton"
        and skeleton["stream"] == "walk"
        and skeleton["names"] == list(walk.skeleton.names)
    )
    assert skeleton["parents"] == [int(p) for p in walk.skeleton.parents] and skeleton["rotations"] == "local-xyzw"
    assert skeleton["humanoid"]["lhumerus"] == "LeftUpperArm"  # each joint's humanoid bone, for binding rigs
    wanted = [e.to_json() for e in events]
    lines = got[1:-1]
    for line, want, event in zip(lines, wanted, events):
        assert line.pop("type") == ("keyframe" if isinstance(event, KeyframeEvent) else want["type"])
        want.pop("type", None)
        assert line == json.loads(json.dumps(want))
    assert len(lines) == len(events) and got[-1] == {"type": "end", "stream": "walk", "instance": 3}
    assert any("pose_rotations" in x for x in lines)


def test_a_late_client_gets_the_open_streams_skeletons_first_and_a_changed_one_again(walk):
    tap = TcpEventsConfig(0).open()
    monitor = Monitor()
    items = _items(walk, frames=100)
    _feed(monitor, tap, items[:50])  # a stream open, no client yet
    late = Reader(tap.port)
    try:
        _feed(monitor, tap, items[50:-1])
        first = late.lines(lambda out: len(out) >= 1)
        assert first[0]["type"] == "skeleton" and first[0]["instance"] == 3
        _feed(monitor, tap, _items(walk, instance=4, frames=40)[:-1])  # the stream starts over: a new skeleton
        again = late.lines(lambda out: any(x["type"] == "skeleton" for x in out))
        assert [x["instance"] for x in again if x["type"] == "skeleton"] == [4]
    finally:
        late.close()
        tap.close()


def test_a_client_that_never_reads_is_dropped_events_not_the_monitor_and_one_that_goes_is_forgotten(walk):
    warned: list[str] = []
    tap = TcpEventsConfig(0, backlog=8192).open(None, warned.append)
    stuck = Reader(tap.port)
    stuck.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    reader = Reader(tap.port)
    gone = Reader(tap.port)
    monitor = Monitor()
    got: list[dict] = []
    reading = threading.Thread(
        target=lambda: got.extend(reader.lines(lambda out: sum(x["type"] == "end" for x in out) == 6))
    )
    try:
        _feed(monitor, tap, _items(walk, frames=1)[:1])  # the three taken
        (server_side,) = [c.sock for c in tap.clients if c.peer == stuck.sock.getsockname()]
        server_side.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)  # the kernel holds little for it
        gone.close()
        reading.start()
        t0 = time.perf_counter()
        events = []
        for k in range(6):  # six takes' worth of events, far more than the stuck client's 8 kB
            events += _feed(monitor, tap, _items(walk, instance=10 + k))
        elapsed = time.perf_counter() - t0
        reading.join(TIMEOUT)
    finally:
        stuck.close()
        reader.close()
        tap.close()
    assert len([x for x in got if x["type"] not in ("skeleton", "end")]) == len(events)  # the reader missed none
    stuck_client_dropped = tap.dropped
    assert stuck_client_dropped > 0 and any("reads too slowly" in w for w in warned)
    # said once per burst of drops, not per event: a burst ends when the kernel takes some bytes (it
    # takes a few between takes, more often on a busy machine: 5 lines of 75 drops idle, 7 loaded)
    slow = sum("reads too slowly" in w for w in warned)
    assert any("gone" in w for w in warned) and 5 * slow < stuck_client_dropped, (slow, stuck_client_dropped)
    assert elapsed < 60  # not blocked by the stuck client (each send is non-blocking)


def test_what_is_still_queued_when_the_monitor_stops_reaches_a_client_that_reads(walk):
    tap = TcpEventsConfig(0).open()
    client = Reader(tap.port)
    client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    got: list[dict] = []
    try:
        monitor = Monitor()
        _feed(monitor, tap, _items(walk, frames=1)[:1])  # the client taken
        (server_side,) = [c.sock for c in tap.clients]
        server_side.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        events: list = []
        for instance in range(4, 24):  # takes until the kernel's buffers are full and lines wait in ours
            events += _feed(monitor, tap, _items(walk, instance=instance))
            queued = sum(len(c.out) for c in tap.clients)
            if queued:
                break
        end = {"type": "end", "stream": "walk", "instance": instance}
        reading = threading.Thread(target=lambda: got.extend(client.lines(lambda out: out and out[-1] == end)))
        reading.start()
        t0 = time.monotonic()
        tap.close()  # sends what is queued first, for 2 s at most
        closing = time.monotonic() - t0
        reading.join(TIMEOUT)
    finally:
        client.close()
    assert queued > 0 and closing < 10
    assert [x for x in got if x["type"] not in ("skeleton", "end")] == [
        json.loads(json.dumps({"type": "keyframe", **e.to_json()} if isinstance(e, KeyframeEvent) else e.to_json()))
        for e in events
    ]
    assert got[-1] == end


def test_the_example_client_reads_with_the_standard_library_alone(walk):
    tree = ast.parse((EXAMPLES / "tcp_events.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported <= set(sys.stdlib_module_names)
    tap = TcpEventsConfig(0).open()
    client = subprocess.Popen(
        [sys.executable, EXAMPLES / "tcp_events.py", "--port", str(tap.port)], stdout=subprocess.PIPE, text=True
    )
    try:
        monitor = Monitor()
        deadline = time.monotonic() + TIMEOUT
        # the example connects when it is up (readable: a connection waits); the monitor takes it with its input
        while not select.select([tap.listener], [], [], 1.0)[0]:
            assert time.monotonic() < deadline and client.poll() is None
        _feed(monitor, tap, _items(walk))
        out, _ = client.communicate(timeout=TIMEOUT)
    finally:
        if client.poll() is None:
            client.kill()
        tap.close()
    lines = out.strip().splitlines()
    assert lines[0] == f"walk: {walk.skeleton.n_joints} joints at 120 fps" and len(lines) > 5
    assert all(x.startswith("walk: keyframe at frame ") for x in lines[1:])


def test_kfm_monitor_serves_them_on_the_port_it_says(tmp_path):
    import re

    from test_vmc import KFM

    monitor = subprocess.Popen(
        [KFM, "monitor", "--events-tcp", "0", "--events", "", "--idle-exit", "5", "--stats-every", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    said = PipeLines(monitor.stderr)  # nothing read ahead lost, as readline() then communicate() loses it
    try:
        line = said.line_with("listening", TIMEOUT)
        port = int(re.search(r"events-tcp tcp://127\.0\.0\.1:(\d+)", line).group(1))
        with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT):
            pass  # it listens there
        monitor.wait(TIMEOUT)
    finally:
        monitor.kill()
        monitor.wait(TIMEOUT)
    assert monitor.returncode == 0, said.rest(TIMEOUT)
