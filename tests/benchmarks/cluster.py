"""Streams over two monitors (``make bench``): the same paced streams through NATS JetStream and over
ZeroMQ, then a monitor killed mid-take on NATS.

- **NATS**: a real nats-server, two ``kfm monitor --nats`` processes sharing the streams by
  partition, the streams replayed from this process at 120 Hz. Latency is from a key's deciding
  frame's publication (its due time: the replays are paced) to the key event's arrival at a
  subscriber here, which reads what JetStream stores.
- **ZeroMQ**: two ``kfm monitor`` processes, half the streams sent to each (ZeroMQ has no sharing:
  a fixed split), their events subscribed to here.
- **Failover**: NATS again at the light load, one monitor killed (SIGKILL) halfway; the takeover
  time is from the kill to the first new key of a stream it ran; the lease's wait ends at the
  survivor's "took partition" line, the rebuild (its open takes' retained frames replayed) is the
  survivor's own "rebuilt in" line. Every stream's stored events are then compared with one
  uninterrupted monitor on the same frames.

Both runs go twice: at ``--streams`` (64, as the issue asks: more than this two-core machine
processes at 120 Hz, so the latency is the backlog's) and at ``--light`` (8, which it keeps up with).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
from record import Record

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
from monitorproc import MonitorProcess  # noqa: E402

CLIP = ROOT / "replay" / "data" / "cmu_16_15_mb75.bvh"  # 31 joints, 120 Hz
RECORD = Record("cluster", "`tests/benchmarks/cluster.py`")
FPS = 120.0


def replay(senders, names: list[str], frames: int) -> list:
    """Every stream paced at 120 Hz from a thread of its own; the replayers (their start times)."""
    from replay import load_motion
    from replay.playback import Replayer

    motion = load_motion(CLIP)
    replayers = [
        Replayer(motion, sender, stream=name, loop=True, frames=frames, rotations=True)
        for sender, name in zip(senders, names)
    ]
    threads = [threading.Thread(target=r.run, daemon=True) for r in replayers]
    for t in threads:
        t.start()
    return replayers, threads


SKIP = 3.0  # s: keys decided this early in the take are left out (a monitor's first refits, its warm-up)


def keep(got, received: list, last_keys: set, frames: int) -> None:
    """A key event a subscriber got (``(topic, doc)`` or None), kept with its arrival time; its stream
    among ``last_keys`` when it is the take's last."""
    if got is not None and got[1] is not None:
        received.append((time.perf_counter(), got[1]))
        if got[1]["segment_end"] == frames - 1:
            last_keys.add(got[1]["stream"])


def latencies(received: list[tuple[float, dict]], starts: dict[str, float]) -> np.ndarray:
    """Seconds from each key's deciding frame's due time to its arrival here (keys decided in the
    first :data:`SKIP` seconds left out)."""
    out = []
    for t, doc in received:
        at = (doc["seq"] + doc["latency_frames"]) / FPS
        if at >= SKIP:
            out.append(t - (starts[doc["stream"]] + at))
    return np.array(out)


def cpu_seconds(pid: int) -> float:
    """User and system CPU seconds process ``pid`` has used (/proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def settle(url: str, monitors: int, partitions: int, timeout: float = 60.0) -> None:
    """Wait until every partition is leased and every monitor holds some (their loops run): the
    measurement starts in the steady state, not in the monitors' start-up. Read every 0.2 s."""
    from test_cluster import lease_holders

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        holders = lease_holders(url)
        if len(holders) == monitors and sum(len(v) for v in holders.values()) == partitions:
            return
        time.sleep(0.2)
    raise TimeoutError(f"the partitions did not settle over {monitors} monitors in {timeout:g} s: {holders}")


def over_nats(url: str, streams: int, frames: int, kill_at: float | None = None, server_pid: int = 0) -> dict:
    from natsserver import reference_events, stored_events

    from replay.playback.nats import NatsSender
    from stream.cli import build_parser
    from stream.cli.common import processor_config
    from stream.cluster import EventReader

    monitors = [MonitorProcess("--nats", url, "--partitions", "16") for _ in range(2)]
    for m in monitors:
        assert m.wait_for("listening on"), m.lines
    settle(url, len(monitors), 16)
    cpu0 = [cpu_seconds(m.process.pid) for m in monitors] + [cpu_seconds(server_pid)]
    names = [f"perf-{i:02d}" for i in range(streams)]
    reader = EventReader(url, final_only=True, new=True)
    sender = NatsSender(url)
    replayers, threads = replay([sender] * streams, names, frames)
    received: list[tuple[float, dict]] = []
    out: dict = {}
    killed_at = None
    victim = None
    end = time.perf_counter() + frames / FPS + 120.0
    last_keys = set()
    while len(last_keys) < streams and time.perf_counter() < end:
        if kill_at is not None and killed_at is None and time.perf_counter() - replayers[0].stats.started >= kill_at:
            victim = monitors[0]
            victim.stop(signal.SIGKILL)
            killed_at = time.perf_counter()
        keep(reader.receive(1.0), received, last_keys, frames)
    for t in threads:
        t.join(60)
    sender.close()
    reader.close()
    if killed_at is None:  # CPU per stream: the monitors' and the server's, over the takes
        cpu = [cpu_seconds(m.process.pid) for m in monitors] + [cpu_seconds(server_pid)]
        used = [b - a for a, b in zip(cpu0, cpu)]
        seconds = frames / FPS
        out["monitor_cpu_per_stream"] = sum(used[:-1]) / seconds / streams  # cores per 120 Hz stream
        out["server_cpu_per_message"] = used[-1] / (sender.sent + 1e-9)  # s per frame message stored
    starts = {name: r.stats.started for name, r in zip(names, replayers)}
    out["latency"] = latencies([(t, d) for t, d in received if killed_at is None or t < killed_at], starts)
    out["last_keys"] = len(last_keys)
    if killed_at is not None:
        survivor = monitors[1]
        took = survivor.first("took partition", killed_at)
        took_at = took or killed_at
        # the killed monitor's streams: keys before the kill, none from the kill until the takeover
        before = {d["stream"] for t, d in received if t < killed_at}
        meanwhile = {d["stream"] for t, d in received if killed_at <= t <= took_at}
        victims = before - meanwhile
        new = [t for t, d in received if t > took_at and d["stream"] in victims]
        out["lease_wait"] = (took - killed_at) if took else float("nan")
        rebuilds = [
            float(m.group(1))
            for t, line in zip(survivor.times, survivor.lines)
            if t > killed_at
            for m in [re.search(r"rebuilt in ([\d.]+) s", line)]
            if m
        ]
        out["rebuild"] = max(rebuilds) if rebuilds else float("nan")
        out["takeover"] = (min(new) - killed_at) if new else float("nan")
    for m in monitors:
        if m is not victim:
            m.stop()
    out["lines"] = [line for m in monitors for line in m.lines if "latency p50" in line or "nats: " in line]
    config = processor_config(build_parser().parse_args(["monitor"]))
    equal = duplicated = 0
    for name in names:
        try:
            stored = stored_events(url, name)
        except AssertionError:
            duplicated += 1
            continue
        equal += stored == reference_events(url, name, config)
    out["equal"], out["duplicated"] = equal, duplicated
    return out


def over_zmq(streams: int, frames: int) -> dict:
    from replay.playback import ZmqSender
    from stream.sinks.zeromq import EventSubscriber

    monitors = [MonitorProcess("--zmq", "127.0.0.1:0", "--events", "127.0.0.1:0") for _ in range(2)]
    endpoints = []
    for m in monitors:
        line = m.wait_for("listening on")
        assert line, m.lines
        found = dict(re.findall(r"(zmq|events) (tcp://[\d.]+:\d+)", line))
        endpoints.append((found["zmq"], found["events"]))
    names = [f"perf-{i:02d}" for i in range(streams)]
    subs = [EventSubscriber(events, "keyframe.") for _, events in endpoints]
    senders = [ZmqSender(endpoints[i % 2][0]) for i in range(streams)]
    for s in senders:
        assert s.wait_for_subscriber(30)
    replayers, threads = replay(senders, names, frames)
    received: list[tuple[float, dict]] = []
    last_keys: set[str] = set()
    end = time.perf_counter() + frames / FPS + 120.0
    while len(last_keys) < streams and time.perf_counter() < end:
        for sub in subs:
            keep(sub.receive(0.05), received, last_keys, frames)
    for t in threads:
        t.join(60)
    for s in senders:
        s.close()
    for sub in subs:
        sub.close()
    for m in monitors:
        m.stop()
    starts = {name: r.stats.started for name, r in zip(names, replayers)}
    lines = [line for m in monitors for line in m.lines if "latency p50" in line]
    return {"latency": latencies(received, starts), "last_keys": len(last_keys), "lines": lines}


def gaps(lines: list[str]) -> int:
    return sum(int(m.group(1)) for line in lines for m in [re.search(r"gaps (\d+)", line)] if m)


def main() -> int:
    from natsserver import NatsServer

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--streams", type=int, default=64, help="streams in the main run (default 64)")
    p.add_argument("--light", type=int, default=8, help="streams in the run this machine keeps up with (default 8)")
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args()
    frames = int(args.seconds * FPS)
    ok = True
    for streams in (args.streams, args.light):
        z = over_zmq(streams, frames)
        with NatsServer() as server:
            n = over_nats(server.url, streams, frames, server_pid=server.process.pid)  # type: ignore[union-attr]
        what = f"{streams} streams x 120 Hz, 2 monitors"
        for label, r in (("ZeroMQ", z), ("NATS", n)):
            lat = r["latency"] * 1000
            ok &= RECORD.report(f"{what}, {label}: gaps", str(gaps(r["lines"])), "0", gaps(r["lines"]) == 0)
            RECORD.report(f"{what}, {label}: frame to key event p50", f"{np.median(lat):.1f} ms")
            RECORD.report(f"{what}, {label}: frame to key event p99", f"{np.percentile(lat, 99):.1f} ms")
            last = r["last_keys"]
            ok &= RECORD.report(
                f"{what}, {label}: streams whose last key came", f"{last}", str(streams), last == streams
            )
        equal = n["equal"]
        ok &= RECORD.report(
            f"{what}, NATS: streams whose keys equal one monitor's", f"{equal}", str(streams), equal == streams
        )
        RECORD.report(f"{what}, NATS: monitor CPU per 120 Hz stream", f"{n['monitor_cpu_per_stream'] * 100:.1f} %")
        RECORD.report(f"{what}, NATS: server CPU per frame message", f"{n['server_cpu_per_message'] * 1e6:.0f} us")
        for line in n["lines"]:
            print("   ", line[:200])
    with NatsServer() as server:
        f = over_nats(server.url, args.light, frames, args.seconds / 2, server.process.pid)  # type: ignore[union-attr]
    what = f"{args.light} streams, one of 2 monitors SIGKILLed"
    RECORD.report(f"{what}: takeover (kill to a new key)", f"{f['takeover']:.2f} s", "a few s", f["takeover"] < 10)
    RECORD.report(f"{what}: the lease's wait (kill to takeover)", f"{f['lease_wait']:.2f} s")
    RECORD.report(f"{what}: the rebuild (open takes replayed)", f"{f['rebuild']:.2f} s")
    equal, twice, last = f["equal"], f["duplicated"], f["last_keys"]
    ok &= RECORD.report(
        f"{what}: streams whose keys equal one monitor's", f"{equal}", str(args.light), equal == args.light
    )
    ok &= RECORD.report(f"{what}: streams with an event stored twice", f"{twice}", "0", twice == 0)
    ok &= RECORD.report(f"{what}: streams whose last key came", f"{last}", str(args.light), last == args.light)
    for line in f["lines"]:
        print("   ", line[:200])
    RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
