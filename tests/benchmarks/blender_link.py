"""The Blender live link (``make bench``; ``make blender`` for its Blender part): what a client of
``kfm monitor --events-tcp`` costs the monitor, paced at 120 Hz with no client, a client that reads
and one that never reads; and, with ``--minutes N``, an N-minute 120 Hz stream into the add-on in
Blender, its pump called every 20 ms as its timer does: keys against the monitor's, markers left,
Blender's memory growth, the cost of a tick, and the time from a key's making to its key in bpy.
Prints each number and writes them into docs/benchmarks.md."""

from __future__ import annotations

import argparse
import select
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from record import Record

from stream.live.config import CandidateConfig

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or "kfm"
RECORD = Record("blender", "The Blender live link: what a client of events over TCP costs the monitor")
LONG = Record("blender-long", "The Blender live link: a long stream into the add-on in bpy (--minutes)")


def paced(client: str, seconds: float) -> tuple[float, float, int, int]:
    """The demo clip looped at 120 Hz (``kfm replay``) into a monitor serving events over TCP, with
    ``client`` connected: "none"; "reader", examples/tcp_events.py in a process of its own, as
    Blender's would be; "stuck", a socket that never reads. Latency p50, p99 (s), frames over
    5 ms, events dropped."""
    from replay.data import DEMO_CLIP
    from stream.live.config import ProcessorConfig
    from stream.loop import LoopConfig, ServingThread
    from stream.sinks import TcpEventsConfig
    from stream.sources import ZmqConfig

    serving = ServingThread(
        ProcessorConfig(candidates=CandidateConfig()),
        [ZmqConfig("tcp://127.0.0.1:0")],
        [TcpEventsConfig(0, backlog=256 << 10)],
        loop=LoopConfig(until_end=True, stats_every=0),
    )
    bound = serving.start(60.0)
    (tap,) = [t for t in serving.roles.taps if hasattr(t, "listener")]
    stuck, reader = None, None
    if client == "stuck":
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect(("127.0.0.1", tap.port))
    elif client == "reader":
        reader = subprocess.Popen(
            [sys.executable, ROOT / "examples" / "tcp_events.py", "--port", str(tap.port)], stdout=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 60.0  # connected: a connection waits to be taken
        while not select.select([tap.listener], [], [], 1.0)[0]:
            assert time.monotonic() < deadline and reader.poll() is None
    frames = int(seconds * 120)
    replay = [KFM, "replay", str(DEMO_CLIP), "--zmq", bound["zmq"], "--loop", "--frames", str(frames), "--wait", "60"]
    subprocess.run(replay, check=True, stderr=subprocess.DEVNULL, timeout=seconds + 120)
    serving.join(120.0)
    serving.stop()
    if stuck is not None:
        stuck.close()
    if reader is not None:
        reader.wait(60.0)
    m = serving.monitor
    over = int(m.latency.counts[np.searchsorted(m.latency.edges, 5e-3) + 1 :].sum())  # bins wholly past 5 ms
    return m.latency.quantile(0.5), m.latency.quantile(0.99), over, tap.dropped


def long_stream(minutes: float) -> None:
    from test_blender_link import _live

    frames = int(minutes * 60 * 120)
    with tempfile.TemporaryDirectory() as tmp:
        report, keys, events = _live({"tick": 0.02, "no_heads": True}, Path(tmp), frames=frames)
    rig = report["rigs"]["walk"]
    wanted = [report["frame_start"] + k.seq for k in keys]
    made = {k.seq: k.arrival + k.latency_ms / 1e3 for k in keys}
    delays = np.array([t - made[seq] for _, seq, t in report["applied"]]) * 1e3
    ticks = np.array(report["ticks"]) * 1e3
    (k0, rss0), (k1, rss1) = report["rss_kb"][1], report["rss_kb"][-1]
    candidates = sum(type(e).__name__ == "CandidateEvent" for e in events)
    LONG.report(
        f"{minutes:g} min at 120 Hz into bpy: keys (= the monitor's), markers left",
        f"{len(rig['frames'])} ({rig['frames'] == wanted}), {len(report['markers'])} of {candidates} candidates",
        "all, 0",
        rig["frames"] == wanted and not report["markers"],
    )
    LONG.report(
        "  Blender's resident memory, from the first keys to the end",
        f"{rss0 / 1024:.0f} -> {rss1 / 1024:.0f} MB ({(rss1 - rss0) / max(k1 - k0, 1):.1f} kB per key)",
    )
    LONG.report(
        "  a tick (pump): p50 / p99 / max; ticks",
        f"{np.percentile(ticks, 50):.3f} / {np.percentile(ticks, 99):.3f} / {ticks.max():.2f} ms; {len(ticks):,}",
    )
    LONG.report(
        "  a key's making to its key in bpy: p50 / p99 (20 ms ticks)",
        f"{np.percentile(delays, 50):.1f} / {np.percentile(delays, 99):.1f} ms",
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="each paced run (default 20)")
    ap.add_argument("--minutes", type=float, default=0.0, help="also stream this long into bpy (make blender)")
    args = ap.parse_args()
    from stream.live.processor import warm_up

    warm_up()
    ok = True
    base = None
    for client in ("none", "reader", "stuck"):
        p50, p99, over, dropped = paced(client, args.seconds)
        base = base or p99
        ok &= RECORD.report(
            f"paced 120 Hz, {args.seconds:g} s, events over TCP, client {client}: latency p50 / p99; dropped",
            f"{p50 * 1e3:.2f} / {p99 * 1e3:.2f} ms, {over} over 5 ms; {dropped} events",
            # within the spread of the p99 itself from one 20 s run to the next (about 1 ms here)
            "p99 within 1 ms of none" if client != "none" else "",
            client == "none" or p99 <= base + 1e-3,
        )
    RECORD.write()
    if args.minutes:
        long_stream(args.minutes)
        LONG.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
