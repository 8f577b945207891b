"""The soak (``make bench``): 16 streams at 120 Hz into one monitor for 10 minutes, garbage between
the frames, one sender killed (SIGKILL) and restarted every minute, every stream recorded. Reports
the monitor's RSS growth after its first minute, frames processed against frames sent, garbage
sent against decode errors counted, and keyframe events per stream; prints each with its goal.

Each sender is a process of its own that counts, in shared memory, every frame and every garbage
message it hands to ZeroMQ, so a sender killed mid-frame still has an exact count; what it had
handed over but ZeroMQ had not sent yet when it was killed is lost with it (at 120 Hz, a frame or
two), and the report says how many that was.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from record import Record

from stream.live.config import CandidateConfig

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
DATA = Path(os.environ.get("KFM_DATA", ROOT.parent / "shared" / "data"))
CLIP = ROOT / "replay" / "data" / "cmu_16_15_mb75.bvh"  # 31 joints, 120 Hz, looped
RECORD = Record("soak", "`tests/benchmarks/soak.py`")
GARBAGE_EVERY = 12  # frames between two garbage messages, per sender: 10 a second each, 160 in all


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def sender(endpoint: str, stream: str, frames, garbage) -> None:
    """One stage: the clip looped at 120 Hz, a malformed message every GARBAGE_EVERY frames."""
    from wire_garbage import zmq_garbage

    from replay import load_motion
    from replay.playback import Replayer, ZmqSender

    # the classes a monitor receives: a SUB drops what is not on a mocap. topic before it is read
    bad = [parts for parts in zmq_garbage().values() if parts[0].startswith(b"mocap.")]
    zmq = ZmqSender(endpoint)
    if not zmq.wait_for_subscriber(30):
        return

    class Counting:
        def skeleton(self, header) -> None:
            zmq.skeleton(header)

        def frame(self, *args) -> None:
            zmq.frame(*args)
            frames.value += 1
            if frames.value % GARBAGE_EVERY == 0:
                zmq.socket.send_multipart(bad[(frames.value // GARBAGE_EVERY) % len(bad)])
                garbage.value += 1

        def frames(self, *args) -> None:  # after a stall, the frames due at once
            zmq.frames(*args)
            before = frames.value
            frames.value += len(args[5])  # (stream, instance, seq, fps, skeleton_id, positions, rotations)
            if frames.value // GARBAGE_EVERY > before // GARBAGE_EVERY:
                zmq.socket.send_multipart(bad[(frames.value // GARBAGE_EVERY) % len(bad)])
                garbage.value += 1

        def end(self, *args) -> None:
            zmq.end(*args)

    try:
        Replayer(load_motion(CLIP), Counting(), stream=stream, speed=1.0, loop=True).run()
    except KeyboardInterrupt:  # stopped: the replay has sent its end-of-stream message
        pass
    finally:
        zmq.close()


class Stage:
    """The sender processes of one stream name, each start a new instance."""

    def __init__(self, ctx, endpoint: str, stream: str) -> None:
        self.ctx, self.endpoint, self.stream = ctx, endpoint, stream
        self.counters: list[tuple] = []
        self.proc = None
        self.start()

    def start(self) -> None:
        frames, garbage = self.ctx.Value("q", 0, lock=False), self.ctx.Value("q", 0, lock=False)
        self.counters.append((frames, garbage))
        self.proc = self.ctx.Process(target=sender, args=(self.endpoint, self.stream, frames, garbage), daemon=True)
        self.proc.start()

    def kill_and_restart(self) -> None:
        self.proc.kill()
        self.proc.join(10)
        self.start()

    def stop(self) -> None:
        import signal

        os.kill(self.proc.pid, signal.SIGINT)  # Ctrl-C: the replay ends its stream (an end-of-stream message)
        self.proc.join(30)

    @property
    def sent(self) -> tuple[int, int]:
        return sum(f.value for f, _ in self.counters), sum(g.value for _, g in self.counters)


def soak(streams: int, minutes: float, kill_every: float) -> bool:
    from stream.live.processor import ProcessorConfig, warm_up
    from stream.loop import LoopConfig, ServingThread
    from stream.sinks import RecorderConfig
    from stream.sources import ZmqConfig

    warm_up()
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as takes:
        per_stream: dict[str, int] = {}

        def count(events) -> None:
            from stream.live.events import KeyframeEvent

            for e in events:
                if isinstance(e, KeyframeEvent):
                    per_stream[e.stream] = per_stream.get(e.stream, 0) + 1

        serving = ServingThread(
            ProcessorConfig(candidates=CandidateConfig()),
            [ZmqConfig("tcp://127.0.0.1:0")],
            [RecorderConfig(takes)],
            LoopConfig(stats_every=0),
            also=count,
        )
        endpoint = serving.start(60)["zmq"]
        monitor = serving.monitor
        stages = [Stage(ctx, endpoint, f"s{i:02d}") for i in range(streams)]
        t0 = time.monotonic()
        samples: list[tuple[float, float]] = []
        kills = 0
        next_kill = t0 + kill_every
        while time.monotonic() - t0 < minutes * 60:
            time.sleep(1.0)
            samples.append((time.monotonic() - t0, rss_mb()))
            if time.monotonic() >= next_kill:
                stages[kills % streams].kill_and_restart()
                kills += 1
                next_kill += kill_every
        for s in stages:
            s.stop()
        # the monitor ends the streams it was told of, and the others (a killed sender's) as it stops
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not monitor.all_ended():
            time.sleep(0.2)
        serving.stop(30)
        c = monitor.counts
        recorded = sum(f.stat().st_size for f in Path(takes).glob("*.bvh")) / 2**20
    sent = sum(s.sent[0] for s in stages)
    garbage = sum(s.sent[1] for s in stages)
    after_warmup = next(r for t, r in samples if t >= 60)
    growth = samples[-1][1] - after_warmup
    lost = sent - c.frames - c.unprocessed
    ok = RECORD.report(
        f"{streams} streams at 120 Hz, {minutes:g} min, recording: RSS growth after the first minute",
        f"{growth:+.1f} MB",
        "<= 20 MB",
        growth <= 20,
    )
    ok &= RECORD.report(
        f"  frames sent / processed / counted unprocessed ({kills} senders killed and restarted)",
        f"{sent:,} / {c.frames:,} / {c.unprocessed:,}",
        f"lost <= {2 * kills} (in a killed sender)",
        0 <= lost <= 2 * kills and c.gaps <= 2 * kills,
    )
    ok &= RECORD.report(
        "  garbage sent / decode errors counted",
        f"{garbage:,} / {c.decode_errors:,}",
        "all counted",
        garbage - kills <= c.decode_errors <= garbage,
    )
    ok &= RECORD.report(
        "  keyframe events per stream: min / median / max; resets; recorded",
        f"{min(per_stream.values())} / {int(np.median(list(per_stream.values())))} / {max(per_stream.values())}; "
        f"{c.resets}; {recorded:,.0f} MB",
        "every stream keyed",
        len(per_stream) == streams and min(per_stream.values()) > 0 and c.errors == 0,
    )
    return ok


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--streams", type=int, default=16)
    parser.add_argument("--kill-every", type=float, default=60.0, metavar="S")
    args = parser.parse_args(argv)
    ok = soak(args.streams, args.minutes, args.kill_every)
    if args.minutes >= 10:  # the docs show full runs only
        RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    threading.current_thread().name = "soak"
    sys.exit(main())
