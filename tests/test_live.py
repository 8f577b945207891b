"""The live pipeline over real loopback sockets: ZeroMQ, OSC, liblo's oscsend and oscdump."""

from __future__ import annotations

import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from piped import PipeLines, piped
from test_events import SCHEMA

from replay import load_motion, wire
from replay.data import DEMO_CLIP
from replay.playback import OscSender, Replayer, ZmqSender
from stream.live.monitor import Monitor
from stream.live.processor import KeyframeProcessor, ProcessorConfig
from stream.loop import LoopConfig, ServingThread
from stream.sinks import OscEventsConfig
from stream.sources import OscConfig, ZmqConfig

KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or shutil.which("kfm")
TIMEOUT = 60


@cache
def demo():
    return load_motion(DEMO_CLIP)


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Served:
    """A monitor serving in a thread (stream.loop.ServingThread); ``bound`` has its endpoints once started."""

    def __init__(self, sources, sinks=(), config: ProcessorConfig | None = None, until_end: bool = True) -> None:
        self.warnings: list[str] = []
        self.events: list = []
        loop = LoopConfig(until_end=until_end, stats_every=0)
        self.serving = ServingThread(config, sources, sinks, loop, also=self.events.extend, log=self.warnings.append)
        self.bound = self.serving.start(TIMEOUT)
        self.monitor = self.serving.monitor

    def join(self) -> Monitor:
        ended = self.serving.join(TIMEOUT)
        self.serving.stop()
        assert ended, "monitor did not finish"
        return self.monitor

    def stop(self) -> None:
        assert self.serving.stop(TIMEOUT), "monitor did not stop"


def key(e) -> tuple:
    return (
        e.seq,
        e.cluster,
        e.score,
        e.segment_start,
        e.segment_end,
        e.latency_frames,
        json.dumps(e.to_json()["pose"]),
    )


def test_in_process_and_over_zeromq_give_the_same_events():
    m = demo()
    config = ProcessorConfig()
    local = KeyframeProcessor(m.skeleton, m.fps, "walk", config)
    expected = local.learn_many(m.positions) + local.flush()
    assert len(expected) > 5

    served = Served([ZmqConfig("tcp://127.0.0.1:0")], config=config)
    sender = ZmqSender(served.bound["zmq"])
    assert sender.wait_for_subscriber(TIMEOUT)
    stats = Replayer(m, sender, stream="walk", speed=0).run()
    monitor = served.join()
    sender.close(linger=0)  # everything arrived
    assert stats.frames == m.n_frames
    assert monitor.counts.frames == m.n_frames and monitor.counts.gaps == 0 and monitor.counts.ended == 1
    assert [key(e) for e in served.events] == [key(e) for e in expected]
    for e in served.events:
        assert list(e.to_json()) == SCHEMA  # the wire's schema, pinned in one list
        assert e.segment_start <= e.seq <= e.segment_end
        assert e.latency_frames <= round(config.max_latency * m.fps)
        assert np.array(e.pose).shape == (m.skeleton.n_joints, 3)


def test_a_turn_runs_with_the_collector_held_off_and_leaves_it_as_it_was():
    import gc

    from stream.loop import _collector_paused

    m = demo()
    seen: list[bool] = []
    loop = LoopConfig(until_end=True, stats_every=0)
    serving = ServingThread(
        None, [ZmqConfig("tcp://127.0.0.1:0")], (), loop, also=lambda _: seen.append(gc.isenabled())
    )
    sender = ZmqSender(serving.start(TIMEOUT)["zmq"])
    assert sender.wait_for_subscriber(TIMEOUT)
    Replayer(m, sender, stream="walk", speed=0).run()
    assert serving.join(TIMEOUT)
    serving.stop()
    sender.close(linger=0)
    assert seen and not any(seen)  # every batch of events was delivered within a turn
    assert gc.isenabled()
    gc.disable()  # a program that turned it off itself keeps it off
    try:
        with _collector_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()
    finally:
        gc.enable()
    with pytest.raises(KeyError):
        with _collector_paused():
            raise KeyError
    assert gc.isenabled()


def test_faults_are_counted_and_no_valid_frame_is_lost():
    import zmq

    m = demo()
    served = Served([ZmqConfig("tcp://127.0.0.1:0")])
    pub = zmq.Context.instance().socket(zmq.XPUB)
    pub.connect(served.bound["zmq"])
    assert pub.poll(TIMEOUT * 1000)
    pub.recv()  # the subscription: the monitor is connected

    def header(instance):
        return wire.skeleton_header("a", instance, m.skeleton, m.fps, m.unit, m.metres_per_unit)

    h1, h2 = header(1), header(2)
    sid = h1["skeleton_id"]
    send = pub.send_multipart

    def frame(instance, seq, positions=None, skeleton_id=sid):
        return wire.encode_frame(
            "a", instance, seq, m.fps, skeleton_id, m.positions[seq] if positions is None else positions
        )

    send(frame(1, 0))  # before any skeleton
    send([b"mocap.frame.a", b"not json", b""])  # garbage
    send(wire.encode_skeleton(h1))
    valid_1 = 0
    for seq in range(100):
        if 70 <= seq < 73:
            continue  # lost frames: a gap of 3
        send(frame(1, seq))
        valid_1 += 1
        if seq == 10:
            send(frame(1, 11, positions=m.positions[11, :5]))  # wrong size: the header says all joints
            bad = frame(1, 11)
            bad[2] = np.full((m.skeleton.n_joints, 3), np.nan, dtype="<f4").tobytes()
            send(bad)  # nan positions
            send(frame(1, 11, skeleton_id=sid + 1))  # a skeleton nobody announced
        if seq == 50:
            send(frame(1, 50))  # repeated
        if seq == 60:
            send(frame(1, 40))  # out of order
    send(wire.encode_skeleton(h2))  # a replay restarted mid-stream
    for seq in range(80):
        send(frame(2, seq))
    send(wire.encode_end("a", 2, 79))
    monitor = served.join()
    pub.close(linger=0)  # all was delivered; a lingering socket would reconnect to whoever binds this port next
    c = monitor.counts
    assert (c.no_skeleton, c.decode_errors, c.unknown_skeleton, c.late, c.gaps, c.resets, c.ended) == (
        1,
        3,
        1,
        2,
        3,
        1,
        1,
    )
    assert c.frames == valid_1 + 80  # every valid frame, before and after the faults, was processed
    assert monitor.streams["a"].instance == 2 and monitor.streams["a"].frames == 80
    assert any("frame 11 has 5 joints, the skeleton" in w for w in served.warnings)
    assert any("before its skeleton" in w for w in served.warnings)
    assert all("\n" not in w for w in served.warnings)


@pytest.mark.slow
def test_a_late_monitor_syncs_within_a_second():
    m = demo()
    port = free_port()
    endpoint = f"tcp://127.0.0.1:{port}"
    sender = ZmqSender(endpoint)  # connects before anyone listens; ZeroMQ reconnects when the monitor binds
    sending = threading.Event()
    replayer = Replayer(m, sender, stream="late", speed=1.0, frames=3 * 120)
    thread = threading.Thread(
        target=replayer.run, kwargs=dict(progress=lambda s, lag: sending.set() if s.frames > 30 else None), daemon=True
    )
    thread.start()
    assert sending.wait(TIMEOUT)  # the replay is well under way
    served = Served([ZmqConfig(endpoint)])
    monitor = served.join()
    thread.join(TIMEOUT)
    sender.close(linger=0)
    c = monitor.counts
    assert c.frames > 0 and c.ended == 1
    assert c.no_skeleton <= m.fps + 1  # at most a second of frames waited for the skeleton's re-send
    assert replayer.stats.skeletons >= 2


def _wait_for_line(proc, pattern: str, deadline: float) -> str:
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if pattern in line:
            return line
    raise AssertionError(f"no line with {pattern!r}")


@pytest.mark.skipif(shutil.which("oscdump") is None, reason="needs liblo-tools (installed by .ci/run)")
def test_osc_in_from_oscsend_and_out_to_oscdump():
    m = demo()
    dump_port = free_port(socket.SOCK_DGRAM)
    dump = subprocess.Popen(["oscdump", "-L", str(dump_port)], stdout=subprocess.PIPE, text=True)
    try:
        # oscdump is a real peer: send probes until it prints one, so it is surely listening
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        deadline = time.monotonic() + TIMEOUT
        got = threading.Event()
        reader = threading.Thread(target=lambda: (_wait_for_line(dump, "/probe", deadline), got.set()), daemon=True)
        reader.start()
        from pythonosc.osc_message_builder import OscMessageBuilder

        ping = OscMessageBuilder("/probe")
        ping.add_arg(1, "i")
        while not got.is_set() and time.monotonic() < deadline:
            probe.sendto(ping.build().dgram, ("127.0.0.1", dump_port))
            got.wait(0.05)
        probe.close()
        assert got.is_set()

        served = Served([OscConfig(0)], [OscEventsConfig(dump_port)])
        port = str(served.bound["osc_port"])
        # oscsend drives our input: the skeleton in parts, a malformed frame, and at the end /mocap/end
        instance = 77
        header = wire.skeleton_header("walk", instance, m.skeleton, m.fps, m.unit, m.metres_per_unit)
        text = json.dumps(header, separators=(",", ":"))
        pieces = [text[i : i + 1000] for i in range(0, len(text), 1000)]
        for k, piece in enumerate(pieces):
            subprocess.run(
                [
                    "oscsend",
                    "localhost",
                    port,
                    "/mocap/skeleton",
                    "siiiis",
                    "walk",
                    str(instance),
                    str(header["skeleton_id"]),
                    str(k),
                    str(len(pieces)),
                    piece,
                ],
                check=True,
                timeout=30,
            )
        subprocess.run(
            ["oscsend", "localhost", port, "/mocap/frame", "sif", "walk", "1", "0.5"], check=True, timeout=30
        )
        sender = OscSender("127.0.0.1", int(port))
        for seq in range(m.n_frames):  # frames carry a blob, which oscsend cannot type
            sender.frame("walk", instance, seq, m.fps, header["skeleton_id"], m.positions[seq])
        subprocess.run(
            ["oscsend", "localhost", port, "/mocap/end", "sii", "walk", str(instance), str(m.n_frames - 1)],
            check=True,
            timeout=30,
        )
        monitor = served.join()
        sender.close()
        assert monitor.counts.decode_errors == 1
        assert any("unexpected OSC message /mocap/frame ,sif" in w for w in served.warnings)
        assert monitor.counts.frames == m.n_frames  # loopback UDP with a 4 MB buffer loses nothing here
        assert len(served.events) > 5
        lines = [_wait_for_line(dump, "/keyframe", time.monotonic() + TIMEOUT) for _ in served.events]
        for line, e in zip(lines, served.events):
            words = line.split()
            i = words.index("/keyframe")
            assert words[i + 1] == "sifif" and words[i + 2] == '"walk"'
            assert int(words[i + 3]) == e.seq and int(words[i + 5]) == e.cluster
            assert float(words[i + 4]) == pytest.approx(e.time, abs=1e-5)
    finally:
        dump.terminate()
        dump.wait(10)
        dump.stdout.close()


def run_queue_wait() -> float:
    """Seconds this thread has spent runnable but waiting for a CPU (the kernel's schedstat
    ``run_delay``); 0.0 where the kernel does not say."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return 0.0


def test_replay_keeps_its_schedule():
    m = demo()

    class Clocked:
        """Records when each frame left (a sink, not a socket), and how long the sending thread
        had waited for a CPU by then."""

        def __init__(self):
            self.times, self.calls, self.waited = [], [], [run_queue_wait()]

        def wait_for_subscriber(self, timeout):
            return True

        def skeleton(self, header):
            pass

        def frame(self, *args):
            self.frames(None, None, None, None, None, [None])

        def frames(
            self, stream, instance, seq, fps, skeleton_id, positions, rotations=None
        ):  # due together: sent at once
            now = time.perf_counter()
            self.times += [now] * len(positions)
            self.calls.append(now)
            self.waited.append(run_queue_wait())

        def end(self, *args):
            pass

    sink = Clocked()
    r = Replayer(m, sink, speed=2.0, frames=240)
    r.run()
    t = np.array(sink.times)
    due = r.stats.started + np.arange(240) / (m.fps * 2.0)
    lag = t - due
    assert np.all(lag >= -1e-4)  # never early
    # The lag the machine does not explain: a frame's lag less the time the sending thread waited
    # for a CPU between the last send before the frame was due and the frame's own send (a busy
    # machine, two `yes` beside the suite, keeps it off the CPU for a slice now and then). A
    # schedule that slips (sleeping too long, from the wrong origin, a period per frame) is not
    # waiting for a CPU, so it shows whole.
    calls, waited = np.array(sink.calls), np.array(sink.waited)
    sent = np.searchsorted(calls, t, side="left") + 1  # each frame's call, in `waited`
    before = np.searchsorted(calls, due, side="right")  # the last call before it was due (0: the start)
    unexplained = lag - (waited[sent] - waited[before])
    # on time: 99% of frames within 5 ms, and no drift: the last frames are as punctual as the first
    assert np.percentile(unexplained, 99) < 0.005 and np.median(unexplained[-10:]) < 0.005, (
        f"lag p99 {np.percentile(lag, 99) * 1e3:.2f} ms, less the CPU waits "
        f"{np.percentile(unexplained, 99) * 1e3:.2f} ms; waited {(waited[-1] - waited[0]) * 1e3:.1f} ms in all"
    )
    fast = Clocked()
    stats = Replayer(m, fast, speed=0, frames=5000, loop=True).run()
    assert stats.frames == 5000 and stats.rate > 5000


def _kfm(*args, **kw):
    assert KFM, "the kfm console script is not installed"
    return subprocess.Popen([KFM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_cli_replay_monitor_listen():
    # port 0: the monitor takes fresh ports from the kernel and says which
    said: dict[subprocess.Popen, tuple[PipeLines, PipeLines]] = {}  # each process's stdout and stderr

    def kfm(*args) -> subprocess.Popen:
        proc = _kfm(*args)
        said[proc] = piped(proc)
        return proc

    def ended(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
        proc.wait(timeout)
        out, err = said[proc]
        return out.rest(TIMEOUT), err.rest(TIMEOUT)

    try:
        monitor = kfm(
            "monitor",
            "--zmq",
            "tcp://127.0.0.1:0",
            "--events",
            "tcp://127.0.0.1:0",
            "--until-end",
            "--stats-every",
            "0",
        )
        line = said[monitor][1].line_with("listening on", TIMEOUT)
        mocap, events = re.search(r"zmq (tcp://\S+), events (tcp://\S+)", line).groups()
        listen = kfm("listen", events, "--count", "12", "--timeout", str(TIMEOUT), "--no-pose")
        final = kfm("listen", events, "--final-only", "--count", "3", "--timeout", str(TIMEOUT), "--no-pose")
        posed = kfm("listen", events, "--final-only", "--count", "2", "--timeout", str(TIMEOUT), "--pose")
        for p in (listen, final, posed):
            said[p][1].line_with("kfm listen: subscribed", TIMEOUT)
        replay = kfm("replay", DEMO_CLIP, "--zmq", mocap, "--stream", "walk", "--speed", "4", "--loop")
        out, err = ended(listen, TIMEOUT + 10)
        assert listen.returncode == 0, err
        docs = [json.loads(x) for x in out.splitlines()]
        # a line without the pose: neither its positions nor the local rotations the replay sent
        assert len(docs) == 12 and all(d["stream"] == "walk" and "pose" not in d for d in docs)
        assert not any("pose_rotations" in d for d in docs)
        # candidates come first, then the keyframes that confirm them (the monitor's default)
        announced = {d["id"] for d in docs if d.get("type") == "candidate"}
        confirmed = [d["candidate"] for d in docs if "type" not in d]
        assert docs[0]["type"] == "candidate" and confirmed and set(confirmed) <= announced
        out, err = ended(final, TIMEOUT + 10)
        assert final.returncode == 0, err
        docs = [json.loads(x) for x in out.splitlines()]
        assert len(docs) == 3 and all("type" not in d and d["candidate"] is not None for d in docs)
        out, err = ended(posed, TIMEOUT + 10)
        docs = [json.loads(x) for x in out.splitlines()]
        assert posed.returncode == 0 and len(docs) == 2, err
        joints = load_motion(DEMO_CLIP).skeleton.n_joints
        assert all(len(d["pose"]) == len(d["pose_rotations"]) == joints for d in docs)  # --pose: both
        replay.send_signal(signal.SIGINT)  # Ctrl-C: a clean end, with an end-of-stream message
        _, r_err = ended(replay, TIMEOUT)
        assert replay.returncode == 0 and "Traceback" not in r_err and "kfm replay: sent" in r_err
        _, m_err = ended(monitor, TIMEOUT)
        assert monitor.returncode == 0, m_err
        summary = m_err.strip().splitlines()[-1]
        assert "ended 1" in summary and "gaps 0" in summary and "decode_errors 0" in summary
    finally:
        for p, pipes in said.items():
            killed = p.poll() is None
            if killed:
                p.kill()
                p.wait(30)
            for lines in pipes:
                lines.join(30)
            if killed:  # what it said before it had to be killed: shown with a failure's captured output
                print(f"killed kfm {' '.join(map(str, p.args[1:3]))}; its stderr: {pipes[1].text()!r}")


@pytest.mark.parametrize("command", ["replay", "monitor", "listen"])
def test_live_commands_have_help(command):
    r = subprocess.run([KFM, command, "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith(f"usage: kfm {command}")


def test_bad_endpoint_is_one_line_exit_2():
    replay = ["replay", str(DEMO_CLIP)]
    for args in (["listen", "nowhere"], [*replay, "--zmq", "nowhere"], ["monitor", "--zmq", "nowhere"]):
        r = subprocess.run([KFM, *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert (
            r.stderr.startswith("kfm: error: argument ")
            and "expected HOST:PORT or a ZeroMQ URL, not 'nowhere'" in r.stderr
        )
    r = subprocess.run(
        [KFM, "monitor", "--zmq", "ipc:///nonexistent/dir/x"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "kfm: error: cannot open sockets:" in r.stderr and "Traceback" not in r.stderr


def test_a_monitor_thread_that_cannot_bind_says_so_at_once():
    first = Served([ZmqConfig("tcp://127.0.0.1:0")], until_end=False)
    try:
        t0 = time.monotonic()
        second = ServingThread(sources=[ZmqConfig(first.bound["zmq"])])
        with pytest.raises(Exception, match="Address already in use"):
            second.start(TIMEOUT)
        assert time.monotonic() - t0 < 5  # the bind error, not the start timeout
        assert second.stop(1.0)
    finally:
        first.stop()


def test_listen_tells_a_timeout_from_success_by_its_exit_status():
    """--count N --timeout S with nothing running: 0 events, exit 1 (2 is a usage error), said in its line."""
    r = subprocess.run(
        [KFM, "listen", f"tcp://127.0.0.1:{free_port()}", "--count", "1", "--timeout", "0.5"],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.splitlines()[-1].startswith("kfm listen: 0 events in ")
    assert r.stderr.splitlines()[-1].endswith("; timed out before --count 1 (exit 1)")
    r = subprocess.run(
        [KFM, "listen", f"tcp://127.0.0.1:{free_port()}", "--timeout", "0.5"],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert r.returncode == 0  # no count asked: the timeout is the end asked for


def test_listen_skips_what_is_not_a_live_event_and_says_why():
    """A publisher of something else on the events' topics: kfm listen names what is wrong with
    each such message, prints the real events and counts what it skipped."""
    import zmq

    from stream.live.events import RetractEvent

    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind("tcp://127.0.0.1:0")
    good = RetractEvent("walk", 0, 3, 40, 1 / 3, 9, 1.25).to_json()
    bad = {"type": "candidate", "stream": "walk", "instance": 0, "id": "three"}
    listen = _kfm("listen", pub.getsockopt(zmq.LAST_ENDPOINT).decode(), "--count", "2", "--timeout", TIMEOUT)
    try:
        deadline = time.monotonic() + TIMEOUT
        while listen.poll() is None and time.monotonic() < deadline:  # until it has two events
            for doc in (bad, good):  # a bad one before each good one: one is skipped before the second
                pub.send_multipart([b"candidate.walk", json.dumps(doc).encode()])
            try:
                listen.wait(0.05)
            except subprocess.TimeoutExpired:
                pass
        out, err = listen.communicate(timeout=TIMEOUT)
    finally:
        listen.kill()
        pub.close()
    assert listen.returncode == 0, err
    assert [json.loads(line) for line in out.splitlines()] == [good, good]
    assert "that is not a live event: candidate event without 'seq'" in err, err
    assert re.search(r"kfm listen: 2 events \(2 retracts\) in [\d.]+ s; \d+ messages? skipped", err), err


def test_the_loops_owner_closes_the_refit_thread_it_made_and_not_one_it_was_given():
    """The core owns no thread (its refits run in the caller's by default); a ServingThread given no
    fitter makes a refit thread and closes it when it ends, and leaves one it was given to its owner."""
    from stream.live.model import InlineFitter, ThreadFitter

    assert isinstance(Monitor().fitter, InlineFitter)
    given = ThreadFitter()
    for fitter in (None, given):
        serving = ServingThread(ProcessorConfig(), [ZmqConfig("tcp://127.0.0.1:0")], fitter=fitter)
        serving.start(TIMEOUT)
        used = serving.monitor.fitter
        assert isinstance(used, ThreadFitter) and (used is given) == (fitter is given)
        used.submit(lambda: None).result(TIMEOUT)  # its worker started
        (thread,) = used._pool._threads
        assert serving.stop(TIMEOUT)
        if fitter is given:
            assert thread.is_alive()  # the caller's to close
        else:
            thread.join(TIMEOUT)
            assert not thread.is_alive()
    given.close()
