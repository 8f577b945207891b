"""The exact optimum over key counts (``make bench``): each count on the shared set's longest clip
(4,593 frames) and on 36,000 frames (CMU trials joined, a five-minute take at 120 Hz), its time and
peak memory each in a process of its own, and on the clip the full table fits for, its keys against
that table's (tests/optimum_reference.py).

    python tests/benchmarks/optimum.py [--timeout S]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from record import Record
from run import CLIP, long_clip, peak_mb

RECORD = Record("optimum", "`tests/benchmarks/optimum.py`, each count once, in a process of its own", width=46)
report = RECORD.report
COUNTS = ("2", "5", "10", "20", "50", "5%", "10%")
GOALS = {4593: (1.0, None), 36_000: (10.0, 1024)}  # seconds, MB


def count(spec: str, n_frames: int) -> int:
    return round(float(spec[:-1]) / 100 * n_frames) if spec.endswith("%") else int(spec)


def clip(n_frames: int) -> np.ndarray:
    if n_frames == 4593:
        from replay import read_bvh

        m = read_bvh(CLIP)
        return m.positions[:, ~m.skeleton.end_site]
    return long_clip(n_frames)


def child(n_frames: int, k: int) -> None:
    """One optimum in this process: print its time (s), peak RSS (MB) and keys."""
    from stream.selection.optimum import optimal_path

    p = clip(n_frames)
    t0 = time.perf_counter()
    path = optimal_path(p, k, counts=[k], to_end=False)  # what kfm extract -k asks
    seconds = time.perf_counter() - t0
    print(json.dumps({"seconds": seconds, "peak_mb": peak_mb(), "keys": path.keys(k).tolist()}))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds a count may take, default 60")
    parser.add_argument("--child", nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(*args.child)
        return 0
    if not CLIP.is_file():
        print(f"no benchmark data: {CLIP}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from optimum_reference import reference_path

    ok = True
    for n_frames, (seconds, megabytes) in GOALS.items():
        ks = [count(c, n_frames) for c in COUNTS]
        table = reference_path(clip(n_frames), max(ks))[2] if n_frames <= 16_000 else None
        for spec, k in zip(COUNTS, ks):
            label = f"optimal: {n_frames:,} frames, k={k}" + (f" ({spec})" if spec.endswith("%") else "")
            try:
                out = subprocess.run(
                    [sys.executable, __file__, "--child", str(n_frames), str(k)],
                    capture_output=True,
                    text=True,
                    check=True,
                    timeout=args.timeout,
                )
            except subprocess.TimeoutExpired:
                ok &= report(label, f"> {args.timeout:.0f} s", f"<= {seconds:g} s", False)
                continue
            r = json.loads(out.stdout.splitlines()[-1])
            value = f"{r['seconds']:.2f} s, {r['peak_mb']:,.0f} MB"
            goal = f"<= {seconds:g} s" + (f", {megabytes} MB" if megabytes else "")
            met = r["seconds"] <= seconds and (megabytes is None or r["peak_mb"] <= megabytes)
            if table is not None:
                same = r["keys"] == table(k).tolist()
                value += ", the table's keys" if same else ", NOT the table's keys"
                met &= same
            ok &= report(label, value, goal, met)
    RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
