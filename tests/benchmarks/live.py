"""Live benchmarks (``make bench``): the processor in-process, and the monitor fed by
``kfm replay`` processes over ZeroMQ loopback. Prints each number and its goal."""

from __future__ import annotations

import argparse
import functools
import math
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from candidates import GOAL_MS, NEAR, PathLog, needed, out_of_reach, reach_row, soonest
from record import Record

from stream.live.config import CandidateConfig
from stream.live.events import CandidateEvent, KeyframeEvent
from stream.live.selector import params_of

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("KFM_DATA", ROOT.parent / "shared" / "data"))
CLIP = DATA / "bvh" / "cmu_13_29.bvh"  # 31 joints with channels, 4593 frames at 120 Hz
# liblsl kept on this machine, for this process and the replays it starts (before pylsl loads)
os.environ["LSLAPICFG"] = str(ROOT / "tests" / "lsl_api.cfg")
KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or "kfm"
SELECTOR = "error"  # --selector


RECORD = Record("live-error", "")


def report(name: str, value: str, goal: str = "", ok: bool = True) -> bool:
    return RECORD.report(name, value, goal, ok)


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def config():
    from stream.live.processor import ProcessorConfig

    # as kfm monitor runs: candidates on (its default)
    return ProcessorConfig(selector=params_of(SELECTOR), candidates=CandidateConfig())


def one_batch(m, rotations: bool = False) -> float:
    """Frames/s of a new processor given the clip ``m`` in one call (its rotations kept for the
    events with ``rotations``, as the monitor keeps a stream's)."""
    from stream.live.processor import KeyframeProcessor

    p = KeyframeProcessor(m.skeleton, m.fps, "bench", config(), rotations=rotations)
    q = m.rotations.astype(np.float32) if rotations else None
    t0 = time.perf_counter()
    p.learn_many(m.positions, None, None, q)
    return m.n_frames / (time.perf_counter() - t0)


def bench_in_process() -> bool:
    """The processor in this process on the clip in one batch (best of 3), with its rotations (best
    of 3), then frame by frame; returns whether the goals were met."""
    from replay import read_bvh
    from stream.live.processor import KeyframeProcessor, warm_up

    warm_up()
    m = read_bvh(CLIP)
    best = max(one_batch(m) for _ in range(3))
    ok = report(
        f"in-process, one batch ({m.n_frames} frames, 31-joint CMU)", f"{best:,.0f} fr/s", ">= 60,000", best >= 60_000
    )
    rotations = max(one_batch(m, True) for _ in range(3))
    ok &= report(
        "  the same, with the clip's rotations kept for the events",
        f"{rotations:,.0f} fr/s",
        ">= 60,000",
        rotations >= 60_000,
    )
    p = KeyframeProcessor(m.skeleton, m.fps, "bench", config())
    p.learn_many(m.positions[:600])
    t = []
    for i in range(600, 1800):
        t0 = time.perf_counter()
        p.learn_one(m.positions[i])
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    ok &= report("in-process, frame by frame: p50 / p99", f"{np.median(t):.3f} / {np.percentile(t, 99):.3f} ms")
    return ok


class Monitoring:
    """A monitor serving in this process, fed by replay subprocesses."""

    def __init__(self, rrd: str | None = None, source: str = "zmq") -> None:
        from stream.loop import LoopConfig, ServingThread
        from stream.sinks import ZmqEventsConfig
        from stream.sources import LslConfig, VmcConfig, ZmqConfig

        self.rec = self.sink = None
        if rrd:
            from stream.view.background import BackgroundSink
            from stream.view.sink import RerunSink
            from stream.view.viewer import open_recording

            self.rec, _ = open_recording("save", rrd)
            self.sink = BackgroundSink(RerunSink(self.rec, config()))
        vmc = source == "vmc"
        self.lsl = f"kfm-bench-{os.getpid()}-{time.monotonic_ns()}" if source == "lsl" else None
        if vmc:
            # the clip's rate: no frames held while the rate is estimated (a quarter of a second, once
            # per sender), so the latency measured is the steady state's
            sources: list = [VmcConfig(0, fps=120.0)]
        else:
            sources = [LslConfig(self.lsl)] if self.lsl else [ZmqConfig("tcp://127.0.0.1:0")]
        self.candidate_ms: list[float] = []
        self.moved: list[int] = []  # each keyframe's, from its candidate

        def events(batch) -> None:
            self.candidate_ms += [e.latency_ms for e in batch if isinstance(e, CandidateEvent)]
            self.moved += [e.moved for e in batch if isinstance(e, KeyframeEvent)]

        self.serving = ServingThread(
            config(),
            sources,
            [ZmqEventsConfig("tcp://127.0.0.1:0")],
            LoopConfig(until_end=True, stats_every=0),
            view=self.sink,
            also=events,
        )
        bound = self.serving.start(30)
        self.monitor = self.serving.monitor
        self.endpoint = bound.get("zmq")
        if vmc:
            self.vmc = f"127.0.0.1:{bound['vmc_port']}"

    def replay(self, *args: str) -> subprocess.Popen:
        if self.lsl:
            where = ["--lsl", self.lsl, "--wait", "30"]
        else:
            where = ["--vmc", self.vmc] if hasattr(self, "vmc") else ["--zmq", self.endpoint]
        return subprocess.Popen(
            [KFM, "replay", str(CLIP), *where, *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )

    def finish(self, procs, timeout=600.0):
        for p in procs:
            p.wait(timeout)
        self.serving.join(timeout)
        self.serving.stop()
        if self.sink is not None:
            self.sink.flush()
            self.rec.flush()
            self.rec.disconnect()
        return self.monitor


def bench_end_to_end(frames: int, rounds: int = 5) -> bool:
    """The monitor fed by kfm replay at --speed 0, in ``rounds`` rounds of ``frames`` frames, each
    beside the processor in this process on the clip doing the same work (best of 3, just before
    it): the goal is that the wire, the decoding and the sinks cost at most 15% of the processor's
    own time, end to end at least 0.85 of in-process. kfm replay sends the clip's rotations, and the
    monitor keeps a stream's rotations for its events, so each round compares that against the
    processor given the rotations too, and ``--no-rotations`` against the processor given positions
    only. A row also gives the first against the second's in-process rate, which counts what keeping
    the rotations costs the processor as if the wire cost it. Each row gives the median of the
    rounds' ratios: this machine's speed moves by 10 to 20% within seconds, and one long run against
    the best of three short ones read anything from 0.76 to 1.03 here."""
    from replay import read_bvh

    m = read_bvh(CLIP)
    rates: dict[bool, list[float]] = {True: [], False: []}  # end to end, by rotations sent
    ratios: dict[bool, list[float]] = {True: [], False: []}  # against in-process doing the same work
    crossed, gaps, errors, counted = [], 0, 0, 0
    for _ in range(rounds):
        base = {}  # in-process frames/s, by rotations kept
        for rotations in (True, False):
            base[rotations] = in_process = max(one_batch(m, rotations) for _ in range(3))
            c, rate = flat_out(Monitoring(), frames, *(() if rotations else ("--no-rotations",)))
            rates[rotations].append(rate)
            ratios[rotations].append(rate / in_process)
            gaps, errors, counted = gaps + c.gaps, errors + c.decode_errors, counted + c.frames
        crossed.append(rates[True][-1] / base[False])

    def row(label: str, rotations: bool) -> bool:
        ratio = float(np.median(ratios[rotations]))
        each = ", ".join(f"{r:.2f}" for r in ratios[rotations])
        measured = f"{max(rates[rotations]):,.0f} fr/s; {ratio:.2f} of in-process (the rounds: {each})"
        return report(label, measured, ">= 0.85 of in-process", ratio >= 0.85)

    ok = row(
        f"end to end over ZeroMQ, --speed 0, {rounds} x {frames:,} frames, rotations sent and kept, against "
        "in-process with the clip's rotations kept too",
        True,
    )
    ok &= row("  the same, positions only (--no-rotations), against in-process on positions only", False)
    ok &= report("  gaps / decode errors", f"{gaps} / {errors}", "0", gaps == 0 and counted == 2 * rounds * frames)
    each = ", ".join(f"{r:.2f}" for r in crossed)
    report(
        "  rotations sent and kept, against in-process on positions only (the rotations' cost counted as the wire's)",
        f"{np.median(crossed):.2f} (the rounds: {each})",
    )
    _, rate = flat_out(Monitoring(), frames, "--batch", "1")
    report("  the same, one frame per message (--batch 1)", f"{rate:,.0f} fr/s")
    return ok


def flat_out(mon: Monitoring, frames: int, *extra: str):
    """``frames`` of the clip from kfm replay at --speed 0 (looped, with ``extra`` flags) into
    ``mon``: its counts once done, and the frames/s it took them at."""
    done = mon.finish([mon.replay("--speed", "0", "--loop", "--frames", str(frames), "--stream", "fast", *extra)])
    s = done.streams["fast"]
    return done.counts, done.counts.frames / (s.last_time - s.first_time)


class Slow:
    """Counts the frames whose processing latency is over 5 ms, after the start-up: the frames
    handled after the one whose arrival made the first fit (the frames before it wait for that fit
    at once, as the model's start-up). That frame's latency is ``start_up`` (s), reported apart."""

    def __init__(self, monitor) -> None:
        self.over = 0
        self.start_up = math.nan
        add = monitor.latency.add

        def counted(seconds) -> None:
            if not math.isnan(self.start_up):
                self.over += int((np.asarray(seconds) > 0.005).sum())
            elif any(s.processor.refits for s in monitor.streams.values()):
                self.start_up = float(np.max(seconds))  # this batch made the first fit
            add(seconds)

        monitor.latency.add = counted


@functools.cache
def reach(frames: int) -> tuple[np.ndarray, float]:
    """What any candidate tracker of the selector's path could do on the clip's first ``frames``
    frames, in stream time (``candidates.soonest``): each committed key's soonest possible
    candidate (ms), and the share of keys that must have had one within 100 ms for the goal
    (``candidates.needed``)."""
    from replay import read_bvh
    from stream.live.processor import KeyframeProcessor

    m = read_bvh(CLIP)
    p = KeyframeProcessor(m.skeleton, m.fps, "reach", config())
    with PathLog() as steps:
        events = p.learn_many(m.positions[:frames]) + p.flush()
    keys = [e.seq for e in events if isinstance(e, KeyframeEvent)]
    announced = sum(isinstance(e, CandidateEvent) for e in events)
    return soonest(steps, keys) / m.fps * 1000, needed(announced, len(keys))


def bench_paced(seconds: float, rrd: str | None = None) -> bool:
    """One replay paced at 120 Hz: per-frame latency, frames over 5 ms after start-up, the refits
    that were not done at their hand-over frame; with ``rrd``, through the Rerun sink (off the
    processing path, on its worker thread), and every frame read back from the saved recording."""
    mon = Monitoring(rrd)
    slow = Slow(mon.monitor)
    frames = int(seconds * 120)
    m = mon.finish([mon.replay("--speed", "1", "--frames", str(frames), "--stream", "paced")])
    p50, p99 = m.latency.quantile(0.5), m.latency.quantile(0.99)
    proc = next(iter(m.streams.values())).processor
    measured = f"{p50 * 1e3:.3f} / {p99 * 1e3:.3f} ms, {slow.over} over 5 ms"
    measured += f" (the first fit's frame: {slow.start_up * 1e3:.1f} ms)"
    waits = f"{proc.refits} refits, {proc.fit_waits} waited"
    if rrd is None:
        ok = report(
            f"paced at 120 Hz, {seconds:g} s: latency p50 / p99, frames over 5 ms ({waits})",
            measured,
            "p99 <= 1 ms, 0 over 5 ms",
            p99 <= 0.001 and slow.over == 0,
        )
        return candidates_rows(mon, frames) and ok
    from rerun.chunk import RrdReader

    logged = sum(
        chunk.num_rows
        for chunk in RrdReader(rrd).stream()
        if chunk.entity_path == "/paced/performer/skeleton" and not chunk.is_static
    )
    ok = report(
        f"paced at 120 Hz, {seconds:g} s, with the Rerun sink (saving an .rrd): latency p50 / p99, frames over "
        f"5 ms, frames in the .rrd ({waits})",
        f"{measured}, {logged:,} of {frames:,}",
        "p99 <= 1.5 ms, 0 over 5 ms, every frame",
        p99 <= 0.0015 and slow.over == 0 and logged == frames == m.counts.frames,
    )
    return candidates_rows(mon, frames) and ok


def candidates_rows(mon: Monitoring, frames: int) -> bool:
    """The candidates of a paced run: their latency from their frame's arrival (wall time) and, for
    the error selector, the keys confirmed within two samples, against the goal, or what any tracker
    of its path could do (:func:`reach`) where it is missed. The thesis rule names no key before it
    commits it, so its candidates are its keys, announced as they commit: no goal of their own."""
    if not mon.candidate_ms:
        return True
    c = np.array(mon.candidate_ms)
    if SELECTOR != "error":
        label = "  candidates (each key's, announced as it commits): latency from their frame's arrival, p50 / p99"
        return report(label, f"{np.median(c):.0f} / {np.percentile(c, 99):.0f} ms")
    confirmed = float(np.mean(np.abs(np.array(mon.moved)) <= NEAR))
    met = bool(np.percentile(c, 99) <= GOAL_MS and confirmed >= 0.8)
    soonest_ms, need = reach(frames)
    ok = report(
        "  candidates: latency from their frame's arrival, p50 / p99; keys confirmed within 2 samples",
        f"{np.median(c):.0f} / {np.percentile(c, 99):.0f} ms, {confirmed:.0%}",
        "p99 <= 100 ms, >= 80%; or out of reach, the curve",
        met or out_of_reach(soonest_ms, need),
    )
    return met or (reach_row(soonest_ms, need, report) and ok)


def bench_source(source: str, hz: float, seconds: float) -> bool:
    """One replay paced at ``hz`` frames per second into the monitor over ``source`` (zmq, vmc or
    lsl): the rate it sustained and the latency it added (arrival -> processed; for LSL, from the
    sample's timestamp, so LSL's own transport counts too)."""
    mon = Monitoring(source=source)
    frames = int(seconds * hz)
    m = mon.finish([mon.replay("--speed", f"{hz / 120:g}", "--frames", str(frames), "--stream", "paced")])
    s = next(iter(m.streams.values()))
    rate = (s.frames - 1) / (s.last_time - s.first_time)
    p50, p99 = m.latency.quantile(0.5), m.latency.quantile(0.99)
    c = m.counts
    # every frame must arrive; the 2 ms latency goal is the ZeroMQ path's at 120 Hz (at 60 Hz the idle
    # processor wakes up slower; VMC decodes OSC and runs forward kinematics in Python, LSL counts from
    # the sample's own time: those are reported)
    goal = source == "zmq" and hz == 120
    ok = c.frames == frames and c.gaps == 0 and c.decode_errors == 0 and (not goal or p99 <= 0.002)
    return report(
        f"{source} at {hz:g} Hz, {seconds:g} s: frames/s, latency p50 / p99",
        f"{rate:,.1f} fr/s, {p50 * 1e3:.3f} / {p99 * 1e3:.3f} ms",
        "every frame" + (", p99 <= 2 ms" if goal else ""),
        ok,
    )


def bench_rerun_throughput(frames: int, rrd: str) -> bool:
    _, rate = flat_out(Monitoring(rrd), frames)
    return report(
        f"  with the Rerun sink, --speed 0, {frames:,} frames", f"{rate:,.0f} fr/s", ">= 20,000", rate >= 20_000
    )


def bench_streams(n: int, seconds: float) -> bool:
    mon = Monitoring()
    procs = [mon.replay("--speed", "1", "--frames", str(int(seconds * 120)), "--stream", f"s{i:02d}") for i in range(n)]
    m = mon.finish(procs)
    c = m.counts
    ok = c.gaps == 0 and c.ended == n and c.frames == n * int(seconds * 120)
    return report(f"{n} streams at 120 Hz, {seconds:g} s: frames, gaps", f"{c.frames:,}, {c.gaps}", "0 gaps", ok)


def bench_memory(minutes: float) -> bool:
    frames = int(minutes * 60 * 120)
    mon = Monitoring()
    samples = []

    def sample():
        while mon.serving.running:
            samples.append((mon.monitor.counts.frames, rss_mb()))
            time.sleep(0.25)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    # x100 (12,000 fr/s) is well within the monitor's rate, so the socket queue stays empty and the
    # growth measured is the monitor's own state, not a backlog of unread messages
    m = mon.finish([mon.replay("--speed", "100", "--loop", "--frames", str(frames), "--stream", "long")])
    sampled = len(samples)  # taken while it ran: a sampler that failed must not pass as no growth
    samples.append((m.counts.frames, rss_mb()))
    after_warmup = next(r for f, r in samples if f >= 20_000)
    growth = samples[-1][1] - after_warmup
    return report(
        f"{minutes:g} min of 120 Hz stream at x100 ({frames:,} frames): RSS growth",
        f"{growth:+.1f} MB",
        "<= 10 MB",
        growth <= 10 and m.counts.frames == frames and sampled >= 10,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    parser.add_argument(
        "--selector",
        choices=("error", "thesis"),
        default="error",
        help="the processors' keyframe selector (default error)",
    )
    args = parser.parse_args(argv)
    global SELECTOR
    SELECTOR = args.selector
    RECORD.name = f"live-{SELECTOR}"
    RECORD.title = f"`tests/benchmarks/live.py --selector {SELECTOR}`"
    print(f"selector: {SELECTOR}")
    if not CLIP.is_file():
        print(f"no benchmark data: {CLIP}", file=sys.stderr)
        return 2
    ok = bench_in_process()
    ok &= bench_end_to_end(20_000 if args.quick else 50_000, 3 if args.quick else 5)
    ok &= bench_paced(5 if args.quick else 20)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        ok &= bench_paced(5 if args.quick else 20, rrd=f"{tmp}/paced.rrd")
        ok &= bench_rerun_throughput(20_000 if args.quick else 50_000, rrd=f"{tmp}/fast.rrd")
    for source in ("zmq", "vmc", "lsl"):
        for hz in (60.0, 120.0):
            ok &= bench_source(source, hz, 5 if args.quick else 10)
    ok &= bench_streams(16, 5 if args.quick else 20)
    ok &= bench_memory(5 if args.quick else 30)
    if not args.quick:  # the docs show full runs only
        RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
