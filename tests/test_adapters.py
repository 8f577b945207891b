"""One contract for every adapter, the way river tests every estimator: each source and sink config
opens (on port 0 where it has a port) and says where, a source returns nothing when idle and turns
every malformed input into a ProtocolError item (which the monitor counts), a sink publishes what
it is given, and ``close()`` twice is harmless. Real sockets on loopback, real liblsl; no sleeps:
every wait is a poll with a timeout."""

from __future__ import annotations

import importlib.util
import json
import os
import select
import socket
import time

import numpy as np
import pytest
import zmq
from studio_garbage import GARBAGE, VALID
from wire_garbage import osc_garbage, zmq_garbage

from replay import load_motion, wire
from replay.data import DEMO_CLIP
from replay.wire import ProtocolError
from stream.live.events import KeyframeEvent
from stream.live.monitor import Monitor
from stream.live.observations import Emitted, Ended, Problem
from stream.live.ports import EventSink, FrameTap, Source
from stream.live.processor import KeyframeProcessor
from stream.roles import Roles
from stream.sinks import LslMarkersConfig, OscEventsConfig, RecorderConfig, TcpEventsConfig, ZmqEventsConfig
from stream.sinks.recorder import Recorder
from stream.sources import (
    LslConfig,
    MvnConfig,
    NatNetConfig,
    NeuronConfig,
    OscConfig,
    RokokoConfig,
    VmcConfig,
    ZmqConfig,
)

TIMEOUT = 30.0
HAVE_LSL = importlib.util.find_spec("pylsl") is not None


def _name(what: str) -> str:
    return f"kfm-contract-{what}-{os.getpid()}-{time.monotonic_ns()}"


SOURCES = {
    "zmq": lambda tmp: ZmqConfig("tcp://127.0.0.1:0"),
    "osc": lambda tmp: OscConfig(0),
    "vmc": lambda tmp: VmcConfig(0),
    "lsl": lambda tmp: LslConfig(_name("in")),
    "natnet": lambda tmp: NatNetConfig(command_port=_silent_server()),
    "mvn": lambda tmp: MvnConfig(0),
    "rokoko": lambda tmp: RokokoConfig(0),
    "neuron": lambda tmp: NeuronConfig(0),
}
STUDIO = ("natnet", "mvn", "rokoko", "neuron")
_SILENT: list[socket.socket] = []


def _silent_server() -> int:
    """A port of ours that a NatNet source may send its requests to (kept open, never answering)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    _SILENT.append(s)
    return s.getsockname()[1]


def _open(config, warned: list[str]):
    return config.open(zmq.Context.instance(), warned.append)


def _wait(source: Source, timeout: float = TIMEOUT) -> bool:
    """True once the poller sees something waiting on ``source``."""
    poller = zmq.Poller()
    poller.register(source.pollable(), zmq.POLLIN)
    return bool(poller.poll(int(timeout * 1000)))


@pytest.fixture(params=list(SOURCES))
def source(request, tmp_path):
    if request.param == "lsl" and not HAVE_LSL:
        pytest.skip("pylsl (liblsl) is in the test extra")
    warned: list[str] = []
    opened = _open(SOURCES[request.param](tmp_path), warned)
    yield request.param, opened, warned
    opened.close()


def test_a_source_opens_says_where_has_nothing_when_idle_and_closes_twice(source):
    kind, opened, warned = source
    assert isinstance(opened.name, str) and opened.name
    if kind == "zmq":
        assert opened.address.startswith("tcp://127.0.0.1:") and not opened.address.endswith(":0")
    elif kind in ("osc", "vmc", "mvn", "rokoko", "neuron"):
        assert isinstance(opened.address, int) and opened.address > 0  # the port the kernel chose
    elif kind == "natnet":
        assert opened.address.startswith("127.0.0.1:")  # the server it asks
    else:
        assert opened.address
    assert opened.receive(100) == []
    assert opened.tick(time.perf_counter()) == []
    assert opened.leftover() == 0
    opened.close()
    opened.close()


def _garbage_in(kind: str, opened) -> int:
    """Send every malformed message of the wire's collection to ``opened``; how many were sent."""
    if kind == "zmq":
        pub = zmq.Context.instance().socket(zmq.XPUB)
        pub.setsockopt(zmq.LINGER, 1000)
        pub.connect(opened.address)
        deadline = time.monotonic() + TIMEOUT
        while not pub.poll(50):  # a SUB sends its subscription when its socket is used: as the loop does
            assert opened.receive(1) == [] and time.monotonic() < deadline, "the source did not subscribe"
        pub.recv()
        # those whose topic is not ``mocap.`` never reach the source: its subscription filters them
        messages = [parts for parts in zmq_garbage().values() if bytes(parts[0]).startswith(b"mocap.")]
        for parts in messages:
            pub.send_multipart(parts)
        pub.close()
        return len(messages)
    port = opened.address
    datagrams = list(osc_garbage().values())
    first: list[bytes] = []
    if kind in STUDIO:
        datagrams = list(GARBAGE[kind]().values())
        port = opened.socket.getsockname()[1]
        if kind == "natnet":  # the server's version first: a frame before it is not read, only counted
            first = VALID["natnet"]()[:2]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in first + datagrams:
            s.sendto(d, ("127.0.0.1", port))
    return len(datagrams)


@pytest.mark.parametrize("kind", ["zmq", "osc", "vmc", "lsl", *STUDIO])
def test_every_malformed_input_is_one_protocol_error_item_that_the_monitor_counts(kind, tmp_path):
    if kind == "lsl" and not HAVE_LSL:
        pytest.skip("pylsl (liblsl) is in the test extra")
    warned: list[str] = []
    opened = _open(SOURCES[kind](tmp_path), warned)
    outlets: list = []
    try:
        sent = _lsl_garbage(opened.address, outlets) if kind == "lsl" else _garbage_in(kind, opened)
        items: list = []
        deadline = time.monotonic() + TIMEOUT
        while len(items) < sent and time.monotonic() < deadline:
            if kind == "lsl":  # the source looks for new streams as it ticks (every half second)
                items += opened.tick(time.perf_counter())
            if _wait(opened, 0.5 if kind == "lsl" else deadline - time.monotonic()):
                items += opened.receive(1000)
            elif kind != "lsl":
                break
        errors = [m for m, _ in items if isinstance(m, ProtocolError)]
        assert len(errors) == len(items) == sent, [str(m) for m, _ in items if not isinstance(m, ProtocolError)]
        assert all("\n" not in str(e) for e in errors)
        monitor = Monitor()
        out = monitor.handle(items)
        assert out.events == [] and len(out.problems) == min(sent, Monitor.WARN_FIRST)
        assert out.observations == [Problem(line) for line in out.problems]  # nothing for a tap or a view
        assert monitor.counts.decode_errors == sent and monitor.counts.frames == 0
    finally:
        opened.close()
        outlets.clear()


def _lsl_garbage(name: str, outlets: list) -> int:
    """LSL MoCap streams named ``name`` that cannot be taken (no skeleton in the description and none
    given; an irregular rate), kept open in ``outlets``; how many."""
    import pylsl

    outlets.append(pylsl.StreamOutlet(pylsl.StreamInfo(name, "MoCap", 7, 120.0, "float32", f"{name}-bare")))
    irregular = pylsl.StreamInfo(name, "MoCap", 6, pylsl.IRREGULAR_RATE, "float32", f"{name}-irregular")
    outlets.append(pylsl.StreamOutlet(irregular))
    return len(outlets)


def _events() -> list[KeyframeEvent]:
    m = load_motion(DEMO_CLIP)
    p = KeyframeProcessor(m.skeleton, m.fps, "walk")
    return [e for e in p.learn_many(m.positions) + p.flush() if isinstance(e, KeyframeEvent)][:3]


def test_every_sink_publishes_what_it_is_given_and_closes_twice(tmp_path):
    events = _events()
    ctx = zmq.Context.instance()
    # ZeroMQ: a subscriber on the address it reports
    pub = ZmqEventsConfig("tcp://127.0.0.1:0").open(ctx)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"keyframe.")
    sub.connect(pub.address)
    got: list = []
    deadline = time.monotonic() + TIMEOUT
    while not got and time.monotonic() < deadline:  # the slow joiner: publish until the first arrives
        pub.publish(events[:1])
        if sub.poll(100):
            got.append(sub.recv_multipart())
    pub.publish([])
    pub.publish(events)
    while len(got) < 1 + len(events) and sub.poll(int(TIMEOUT * 1000)):
        got.append(sub.recv_multipart())
    assert [json.loads(b)["seq"] for _, b in got[-len(events) :]] == [e.seq for e in events]
    sub.close()
    # OSC: datagrams to a port of ours
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(TIMEOUT)
        osc = OscEventsConfig(peer.getsockname()[1]).open()
        osc.publish([])
        osc.publish(events)
        addresses = [next(wire.osc.read_packet(peer.recv(65535)))[0] for _ in events]
        assert addresses == ["/keyframe"] * len(events)
    sinks: list = [pub, osc]
    if HAVE_LSL:
        sinks.append(LslMarkersConfig(_name("out")).open())
        sinks[-1].publish(events)
    for sink in sinks:
        assert isinstance(sink, EventSink) and not isinstance(sink, FrameTap) and sink.name and sink.address
        sink.close()
        sink.close()
    recorder = RecorderConfig(str(tmp_path / "takes")).open(None, print)
    assert isinstance(recorder, FrameTap) and not isinstance(recorder, EventSink)
    assert recorder.address == str(tmp_path / "takes") and (tmp_path / "takes").is_dir()
    recorder.close()
    recorder.close()
    # TCP: a tap too (skeletons and ends besides the events); a client reads the events as lines
    tcp = TcpEventsConfig(0).open(None, print)
    assert isinstance(tcp, FrameTap) and not isinstance(tcp, EventSink) and tcp.name and tcp.port > 0
    with socket.create_connection(("127.0.0.1", tcp.port), timeout=TIMEOUT) as client:
        assert select.select([tcp.listener], [], [], TIMEOUT)[0]  # the connection waits to be accepted
        tcp.events(events)  # accepted as the loop would: on its next call
        reader = client.makefile("rb")
        lines = [json.loads(reader.readline()) for _ in events]
        reader.close()
    assert [d["seq"] for d in lines] == [e.seq for e in events] and {d["type"] for d in lines} == {"keyframe"}
    tcp.close()
    tcp.close()


def test_the_recorder_as_a_bare_tap_of_the_monitor_writes_every_frame_and_key(tmp_path):
    """No sockets: the monitor fed decoded messages, the recorder its only tap."""
    m = load_motion(DEMO_CLIP)
    warned: list[str] = []
    recorder = Recorder(tmp_path, warned.append)
    monitor = Monitor()
    roles = Roles.of([recorder], warned.append)
    header = wire.skeleton_header("walk", 3, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    skeleton = wire.decode_zmq(wire.encode_skeleton(header))
    frames = [
        wire.FrameMessage("walk", 3, k, k / m.fps, header["skeleton_id"], p)
        for k, p in enumerate(m.positions.astype(np.float32))
    ]
    events = []
    for items in ([(skeleton, 0.0)] + [(f, 0.0) for f in frames[:200]], [(f, 0.0) for f in frames[200:]]):
        out = monitor.handle(items)
        roles.deliver(out)
        events += out.events
    out = monitor.handle([(wire.EndMessage("walk", 3, m.n_frames - 1), 0.0)])
    assert isinstance(out.observations[-1], Ended) and isinstance(out.observations[-2], Emitted)  # keys, then end
    roles.deliver(out)
    events += out.events
    recorder.close()
    assert monitor.counts.frames == m.n_frames and monitor.counts.ended == 1 and not warned
    from replay import read_bvh

    taken = read_bvh(tmp_path / "walk.bvh")
    assert taken.n_frames == m.n_frames
    np.testing.assert_allclose(
        taken.positions[:, [taken.skeleton.index(n) for n in m.skeleton.names]], m.positions, atol=2e-4
    )
    keys = [json.loads(line) for line in (tmp_path / "walk.keys.jsonl").read_text().splitlines()]
    assert keys == [e.to_json() for e in events if isinstance(e, KeyframeEvent)] and len(keys) >= 5


def test_the_view_opens_from_its_config_takes_every_call_and_closes_twice_in_bounded_time(tmp_path):
    """The Rerun view as an adapter: a RerunConfig opens the background sink (saving to an .rrd here),
    the monitor feeds it as its view, and closing it (twice) writes every frame, within its bound."""
    from rerun.chunk import RrdReader

    from stream.live.ports import ViewSink
    from stream.loop import open_adapters
    from stream.view.adapter import RerunConfig

    m = load_motion(DEMO_CLIP)
    rrd = tmp_path / "view.rrd"
    warned: list[str] = []
    _, (view,) = open_adapters([], [RerunConfig("save", str(rrd))], None, warned.append)
    assert isinstance(view, ViewSink) and not isinstance(view, (EventSink, FrameTap))
    assert view.name == "rerun" and view.address == f"save {rrd}" and warned == [view.where]
    roles = Roles.of([view], warned.append)
    monitor = Monitor(watched=roles.watching)
    header = wire.skeleton_header("walk", 3, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    frames = [
        wire.FrameMessage("walk", 3, k, k / m.fps, header["skeleton_id"], p)
        for k, p in enumerate(m.positions.astype(np.float32))
    ]
    roles.deliver(monitor.handle([(wire.decode_zmq(wire.encode_skeleton(header)), 0.0)] + [(f, 0.0) for f in frames]))
    t0 = time.monotonic()
    view.close()
    view.close()
    assert time.monotonic() - t0 < view.drain_timeout + 3 * view.close_timeout
    logged = sum(
        c.num_rows
        for c in RrdReader(str(rrd)).stream()
        if c.entity_path == "/walk/performer/skeleton" and not c.is_static
    )
    assert logged == m.n_frames and len(warned) == 1, warned
    # a viewer that is not there: one line, and a view that shows nothing
    said: list[str] = []
    with socket.socket() as held:  # a port of ours that nothing listens on: connections are refused
        held.bind(("127.0.0.1", 0))
        url = f"rerun+http://127.0.0.1:{held.getsockname()[1]}/proxy"
        none = RerunConfig("connect", url).open(None, said.append)
    assert len(said) == 1 and said[0].endswith("going on without the viewer") and none.recording is None
    none.frames("walk", np.arange(2), np.zeros((2, 3, 3)), np.zeros((2, 1)), np.zeros(2), 1)
    none.close()
    none.close()
