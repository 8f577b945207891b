"""Benchmarks (``make bench``): print the numbers the README quotes, and each goal.

Each timing is the best of several runs, so that a busy moment of the
machine does not count. Run from the repository root; the data is
``../shared/data`` (or ``KFM_DATA``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from record import Record

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("KFM_DATA", ROOT.parent / "shared" / "data"))
CLIP = DATA / "bvh" / "cmu_13_29.bvh"


def best_of(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls, seconds."""
    fn()  # warm caches and imports
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


RECORD = Record("run", "`tests/benchmarks/run.py`, timings the best of 7 runs", width=46)
report = RECORD.report


def bench_parse(repeat: int) -> bool:
    from replay import read_bvh

    text = CLIP.read_text()
    start = text.index("\n", text.index("Frame Time")) + 1
    body = text[start:]
    lines = body.splitlines()
    # numpy's own fastest way to turn the motion numbers into floats, from text already in memory
    numpy_floats = min(
        best_of(lambda: np.loadtxt(lines), repeat),
        best_of(lambda: np.fromstring(body, sep=" "), repeat),
    )
    ours = best_of(lambda: read_bvh(CLIP), repeat)
    ratio = ours / numpy_floats
    print(f"{CLIP.name}: {len(lines)} frames, {CLIP.stat().st_size / 1e6:.1f} MB")
    report("numpy: motion text -> floats", f"{numpy_floats * 1e3:.1f} ms", "", True)
    report("read_bvh: read, parse, forward kinematics", f"{ours * 1e3:.1f} ms", "", True)
    return report("read_bvh / numpy", f"{ratio:.2f}x", "<= 2x", ratio <= 2.0)


def bench_pipeline(repeat: int) -> bool:
    from replay import read_bvh
    from stream import extract_keyframes

    ok = True
    for features in ("lri", "cartesian"):
        t = best_of(lambda: extract_keyframes(read_bvh(CLIP), k=5, features=features), repeat)
        ok &= report(f"parse + thesis pipeline, {features}, k=5", f"{t * 1e3:.0f} ms", "<= 250 ms", t <= 0.25)
    return ok


def bench_features(repeat: int) -> bool:
    from replay import read_bvh
    from stream import LRI

    m = read_bvh(CLIP)
    lri = LRI(m.skeleton)
    t = best_of(lambda: lri(m.positions), repeat)
    report(f"LRI features, {m.n_frames} frames", f"{m.n_frames / t:,.0f} fr/s", "", True)
    one = m.positions[100:101]
    t1 = best_of(lambda: lri(one), repeat * 20)
    report("LRI features, one frame", f"{t1 * 1e6:.0f} us", "", True)
    return True


LONG_CLIPS = ("cmu_13_29", "cmu_01_01", "cmu_131_01")  # three 31-joint CMU trials, end to end as often as needed


def long_clip(n_frames: int) -> np.ndarray:
    """(n_frames, 31, 3) joint positions: the shared set has no clip this long, so CMU trials of one
    skeleton follow each other (a jump at each seam, as a take cut together would have)."""
    from replay import read_bvh

    parts = []
    for name in LONG_CLIPS:
        m = read_bvh(DATA / "bvh" / f"{name}.bvh")
        parts.append(m.positions[:, ~m.skeleton.end_site])
    reps = -(-n_frames // sum(len(p) for p in parts))
    return np.concatenate(parts * reps)[:n_frames]


def peak_mb() -> float:
    """This process's peak resident memory since it started (VmHWM: the getrusage figure of a
    child carries its parent's peak over the exec)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024


def bench_optimal() -> bool:
    """The exact optimum at 5% keyframes: the shared set's longest clip, and longer ones each in a
    process of its own (so that its peak memory is its own: optimum.py's child)."""
    import json
    import subprocess

    from replay import read_bvh
    from stream.selection.selectors import greedy, minimax, optimal_path, uniform

    m = read_bvh(CLIP)
    p = m.positions[:, ~m.skeleton.end_site]
    k = round(0.05 * m.n_frames)
    t = best_of(lambda: optimal_path(p, k, counts=[k]), 3)
    ok = report(f"optimal: {m.n_frames} frames, k={k} (5%)", f"{t:.2f} s", "<= 1 s", t <= 1)
    for name, fn in (
        ("uniform", lambda: uniform(m.positions, k)),
        ("greedy", lambda: greedy(p, k)),
        ("minimax", lambda: minimax(p, k)),
    ):
        t = best_of(fn, 3)
        report(f"{name}: same clip and k", f"{t * 1e3:.0f} ms", "", True)
    for n, seconds, megabytes in ((20_000, 30, None), (50_000, None, 1024)):
        k = round(0.05 * n)
        child = [sys.executable, str(Path(__file__).with_name("optimum.py")), "--child", str(n), str(k)]
        r = json.loads(subprocess.run(child, capture_output=True, text=True, check=True).stdout.splitlines()[-1])
        assert len(r["keys"]) == k
        label = f"optimal: {n:,} frames (CMU joined), k={k}"
        if seconds is not None:
            ok &= report(label, f"{r['seconds']:.1f} s", f"<= {seconds} s", r["seconds"] <= seconds)
        else:
            report(label, f"{r['seconds']:.1f} s", "", True)
        if megabytes is not None:
            peak = f"{r['peak_mb']:,.0f} MB"
            ok &= report(f"optimal: peak memory, {n:,} frames", peak, "<= 1 GB", r["peak_mb"] <= megabytes)
    return ok


def bench_keyer(repeat: int) -> bool:
    """The live error selector alone, fed the clip in one go and frame by frame."""
    from replay import read_bvh
    from stream import ProcessorConfig
    from stream.live.selector import ErrorParams, ErrorSelector

    m = read_bvh(CLIP)
    config = ProcessorConfig()
    _, _, latency_frames = config.frames(m.fps)
    selector = ErrorSelector.for_stream(m.skeleton, m.fps, ErrorParams(), latency_frames, m.positions[0])
    seq = np.arange(m.n_frames)
    x = selector.features(m.positions)
    keep = np.isin(seq, selector.sampled(seq))

    def run(chunk):  # every frame arrives; the keyer takes the sampled ones, as in the processor
        keyer = selector.new_keyer()
        for lo in range(0, m.n_frames, chunk):
            k = keep[lo : lo + chunk]
            keyer.push(x[lo : lo + chunk][k], seq[lo : lo + chunk][k])
        keyer.flush()

    t = best_of(lambda: run(m.n_frames), repeat)
    report("error selector (keyer), one batch", f"{m.n_frames / t:,.0f} fr/s", "", True)
    t = best_of(lambda: run(1), repeat)
    return report("error selector (keyer), frame by frame", f"{t / m.n_frames * 1e6:.1f} us/frame", "", True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs per timing (the best counts), default 7")
    args = parser.parse_args(argv)
    if not CLIP.is_file():
        print(f"no benchmark data: {CLIP}", file=sys.stderr)
        return 2
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, {os.cpu_count()} cores")
    ok = bench_parse(args.repeat)
    ok &= bench_pipeline(args.repeat)
    ok &= bench_features(args.repeat)
    ok &= bench_keyer(args.repeat)
    ok &= bench_optimal()
    RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
