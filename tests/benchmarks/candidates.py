"""What a candidate's lead costs the keys (``make bench``): the error selector at delay bounds from
0.1 to 1 s on the shared set's 120 Hz clips, in-process (latency in stream time, from the key
frame's arrival to its announcement): candidates' latency p50 / p99, the share confirmed within two
samples of where they were announced, retracts per key, and the committed keys' RMSE over the exact
optimum's with as many keys (median over clips, and its 90th percentile). The curve, candidates' p99
against that ratio, is examples/candidates.png.

    python tests/benchmarks/candidates.py [--plot PNG]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from record import Record
from run import DATA, ROOT

from stream.live.config import CandidateConfig
from stream.live.selector import ErrorParams

RECORD = Record("candidates", "`tests/benchmarks/candidates.py`, in-process, stream time", width=46)
report = RECORD.report
BOUNDS = (0.1, 0.15, 0.2, 0.25, 0.35, 0.5, 0.75, 1.0)
PLOT = ROOT / "examples" / "candidates.png"


def clips() -> list:
    from replay import load_motion

    files = sorted(DATA.glob("**/*.bvh")) + sorted(DATA.glob("**/*.amc"))
    return [m for m in (load_motion(f) for f in files) if m.fps == 120]


def at_bound(motions: list, bound: float, optimum) -> dict:
    """The error selector at ``bound`` over ``motions``: candidates' latencies (ms), confirmed within
    two samples, retracts, keys, and each clip's RMSE over the optimum's."""
    from stream.live.events import CandidateEvent, KeyframeEvent, RetractEvent
    from stream.live.processor import KeyframeProcessor, ProcessorConfig

    latency: list[float] = []
    near = retracts = keys = 0
    ratios = []
    for m in motions:
        cfg = ProcessorConfig(selector=ErrorParams(), max_latency=bound, candidates=CandidateConfig())
        p = KeyframeProcessor(m.skeleton, m.fps, "c", cfg)
        committed = []
        for e in p.learn_many(m.positions) + p.flush():
            if isinstance(e, CandidateEvent):
                latency.append(e.latency_frames / m.fps * 1000)
            elif isinstance(e, RetractEvent):
                retracts += 1
            elif isinstance(e, KeyframeEvent):
                keys += 1
                near += abs(e.moved) <= 8
                committed.append(e.seq)
        ratios.append(rmse(m, np.unique(committed)) / optimum(m, len(set(committed))))
    return {"latency": np.array(latency), "near": near, "retracts": retracts, "keys": keys, "ratios": np.array(ratios)}


def body(m) -> np.ndarray:
    return m.positions[:, ~m.skeleton.end_site]


def rmse(m, keys: np.ndarray) -> float:
    """The keys' RMSE over the body's joints, as ``kfm evaluate`` measures it."""
    from stream.evaluation.metrics import reconstruction_error

    return reconstruction_error(m.positions, keys, m.height, np.flatnonzero(~m.skeleton.end_site)).rmse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", default=str(PLOT), help=f"the curve's PNG, default {PLOT.relative_to(ROOT)}")
    args = parser.parse_args(argv)
    from stream.selection.optimum import optimal_path

    motions = clips()
    if not motions:
        print(f"no benchmark data: {DATA}", file=sys.stderr)
        return 2
    cache: dict[tuple[int, int], float] = {}

    def optimum(m, k: int) -> float:
        if (id(m), k) not in cache:
            p = body(m)
            cache[id(m), k] = math.sqrt(optimal_path(p, k, counts=[k]).cost[k] / p[:, :, 0].size)
        return cache[id(m), k]

    from stream.live.config import ProcessorConfig

    default = ProcessorConfig().max_latency
    ok = True
    points = []
    for bound in BOUNDS:
        r = at_bound(motions, bound, optimum)
        lat, ratios = r["latency"], r["ratios"]
        p99 = float(np.percentile(lat, 99))
        points.append((bound, p99, float(np.median(ratios))))
        confirmed = r["near"] / r["keys"]
        ok &= report(
            f"--max-latency {bound:g}{' (the default)' if bound == default else ''}: candidates p50 / p99, "
            "confirmed within 2 samples, retracts per key; "
            f"keys' RMSE over the optimum's, median (p90) of {len(motions)} clips",
            f"{np.median(lat):.0f} / {p99:.0f} ms, {confirmed:.0%}, {r['retracts'] / r['keys']:.2f}; "
            f"{np.median(ratios):.3f} ({np.percentile(ratios, 90):.3f})",
            "p99 <= 100 ms, >= 80%" if bound == default else "",  # the goal, at the default bound
            bound != default or (p99 <= 100 and confirmed >= 0.8),
        )
    plot(points, args.plot)
    RECORD.write()
    return 0 if ok else 1


def plot(points: list[tuple[float, float, float]], out: str) -> None:
    """Candidates' p99 (ms) against the keys' ratio to the optimum, a point per bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    bounds, p99, ratio = zip(*points)
    ax.plot(p99, ratio, "o-", color="#1f77b4")
    for b, x, y in points:
        ax.annotate(f"{b:g} s", (x, y), textcoords="offset points", xytext=(6, 4), fontsize=8)
    ax.axvline(100, color="#999", lw=0.8, ls="--")
    ax.set_xlabel("candidates' latency p99 (ms, from the key frame's arrival)")
    ax.set_ylabel("committed keys' RMSE over the optimum's (median)")
    ax.set_title("error selector, --max-latency from 0.1 to 1 s, shared 120 Hz clips", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(main())
