"""What a candidate's lead costs the keys (``make bench``): the error selector at delay bounds from
0.1 to 1 s on the shared set's 120 Hz clips, in-process (latency in stream time, from the key
frame's arrival to its announcement): candidates' latency p50 / p99, the share confirmed within two
samples of where they were announced, retracts per key, and the committed keys' RMSE over the exact
optimum's with as many keys (median over clips, and its 90th percentile). The curve, candidates' p99
against that ratio, is examples/candidates.png.

At the default bound it also measures what any tracker could do with the selector's path. A
candidate is a key the path names, announced at a sample, its latency counted from its own frame;
it is confirmed within two samples when the committed key lands within two samples of that frame.
So for each committed key, the least latency such a candidate could have had is the least
``sample - frame`` over the keys the path named within two samples of it (:func:`soonest`). The
share of keys for which that is within 100 ms bounds the share of keys confirmed within two
samples by a candidate announced within 100 ms; with a p99 of 100 ms at most 1% of candidates come
later (with this tracker's candidates per key, ``c``: ``c``% of the keys), so under ``80 - c``% no
tracker of this path meets the goal (p99 <= 100 ms, 80% confirmed within two samples). The bound
would have to change, and the curve shows what that costs the keys: the issue's second form, where
the default is chosen from the curve.

    python tests/benchmarks/candidates.py [--plot PNG]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from record import Record
from run import DATA, ROOT

from stream.live.candidates import CandidateTracker
from stream.live.config import CandidateConfig
from stream.live.selector import ErrorParams

RECORD = Record("candidates", "`tests/benchmarks/candidates.py`, in-process, stream time", width=46)
report = RECORD.report
BOUNDS = (0.1, 0.15, 0.2, 0.25, 0.35, 0.5, 0.75, 1.0)
PLOT = ROOT / "examples" / "candidates.png"
NEAR = 8  # two samples of the error selector at 120 Hz (frames)
GOAL_MS = 100.0


def clips() -> list:
    from replay import load_motion

    files = sorted(DATA.glob("**/*.bvh")) + sorted(DATA.glob("**/*.amc"))
    return [m for m in (load_motion(f) for f in files) if m.fps == 120]


class PathLog:
    """What every :class:`CandidateTracker` is given while it is installed (``with PathLog() as log``):
    for each step, its sample and the provisional and committed keys (frames), in order."""

    def __enter__(self) -> list[tuple[int, list[int], list[int]]]:
        self.steps: list[tuple[int, list[int], list[int]]] = []
        self._step = step = CandidateTracker.step

        def logged(tracker, at, provisional, committed, commit_after):
            self.steps.append((at, list(provisional), list(committed)))
            return step(tracker, at, provisional, committed, commit_after)

        CandidateTracker.step = logged  # type: ignore[method-assign]
        return self.steps

    def __exit__(self, *exc) -> None:
        CandidateTracker.step = self._step  # type: ignore[method-assign]


def soonest(steps: list[tuple[int, list[int], list[int]]], keys: list[int], near: int = NEAR) -> np.ndarray:
    """For each committed key, the least latency (frames) a candidate confirmed within ``near`` frames
    of where it was announced could have had: over the steps, the least ``at - p`` for a key ``p``
    the path named within ``near`` of it (the key itself where it was committed). A tracker announces
    only what the path names, at a step, and a candidate's latency counts from its own frame; a key
    the steps never name (one the stream's end commits) counts from the last step."""
    lag = []
    for key in keys:
        last = steps[-1][0] - key if steps else 0
        lags = [at - p for at, provisional, committed in steps for p in provisional + committed if abs(p - key) <= near]
        lag.append(min(lags, default=last))
    return np.array(lag, dtype=np.int64)


def at_bound(motions: list, bound: float, optimum) -> dict:
    """The error selector at ``bound`` over ``motions``: candidates' latencies (ms), confirmed within
    two samples, retracts, keys, each clip's RMSE over the optimum's, and the soonest each key's
    candidate could have come (ms: :func:`soonest`)."""
    from stream.live.events import CandidateEvent, KeyframeEvent, RetractEvent
    from stream.live.processor import KeyframeProcessor, ProcessorConfig

    latency: list[float] = []
    soonest_ms: list[np.ndarray] = []
    near = retracts = keys = sooner = 0
    ratios = []
    for m in motions:
        cfg = ProcessorConfig(selector=ErrorParams(), max_latency=bound, candidates=CandidateConfig())
        p = KeyframeProcessor(m.skeleton, m.fps, "c", cfg)
        committed, announced, lags = [], {}, []  # lags: each key's candidate's, if within two samples
        with PathLog() as steps:
            events = p.learn_many(m.positions) + p.flush()
        for e in events:
            if isinstance(e, CandidateEvent):
                latency.append(e.latency_frames / m.fps * 1000)
                announced[e.id] = e.latency_frames
            elif isinstance(e, RetractEvent):
                retracts += 1
            elif isinstance(e, KeyframeEvent):
                keys += 1
                near += abs(e.moved) <= NEAR
                committed.append(e.seq)
                lags.append(announced[e.candidate] if abs(e.moved) <= NEAR else None)
        least = soonest(steps, committed)
        sooner += sum(lag is not None and lag < s for lag, s in zip(lags, least))  # soonest's claim: none
        soonest_ms.append(least / m.fps * 1000)
        ratios.append(rmse(m, np.unique(committed)) / optimum(m, len(set(committed))))
    return {
        "latency": np.array(latency),
        "near": near,
        "retracts": retracts,
        "keys": keys,
        "ratios": np.array(ratios),
        "soonest": np.concatenate(soonest_ms),
        "sooner": sooner,
    }


def needed(candidates: int, keys: int) -> float:
    """The share of the keys that must have had a candidate within 100 ms for the goal: 80% less the
    1% of ``candidates`` a p99 lets come later, as a share of the ``keys``."""
    return 0.8 - 0.01 * candidates / keys


def out_of_reach(soonest_ms: np.ndarray, need: float, sooner: int = 0) -> bool:
    """Whether no tracker of the path meets the goal: fewer than ``need`` of the keys could have had
    a candidate within 100 ms (:func:`soonest`, ms), and no real candidate came sooner than that
    bound says any could (``sooner``: else the bound is wrong)."""
    return bool(np.mean(soonest_ms <= GOAL_MS) < need) and sooner == 0


def reach_row(soonest_ms: np.ndarray, need: float, report, sooner: int = 0) -> bool:
    """The row under the default bound's: how soon each committed key's candidate could have come
    on that path at best (:func:`soonest`), and the share of keys that could have had one within
    100 ms. That share bounds the share confirmed within two samples by a candidate announced within
    100 ms, so under ``need`` (:func:`needed`) no tracker of this path meets the goal (the issue's
    second form then holds: the bound would have to change, and the curve chooses the default).
    ``sooner``: the keys whose candidate, confirmed within two samples, came sooner than
    :func:`soonest` says any could (none, or the bound is wrong and the row fails). Returns
    :func:`out_of_reach`."""
    share = float(np.mean(soonest_ms <= GOAL_MS))
    p50, p90, p99 = np.percentile(soonest_ms, [50, 90, 99])
    return report(
        "  the soonest any tracker of this path could announce each key's candidate (within 2 samples "
        "of it), p50 / p90 / p99; share of keys by 100 ms (a bound on those confirmed that soon)",
        f"{p50:.0f} / {p90:.0f} / {p99:.0f} ms; {share:.0%} ({sooner} candidates sooner)",
        f"< {need:.1%}: out of the path's reach, the curve chooses",
        out_of_reach(soonest_ms, need, sooner),
    )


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
        met = p99 <= GOAL_MS and confirmed >= 0.8  # the goal, at the default bound
        need = needed(len(lat), r["keys"])
        if bound == default and not met:  # its second form: out of this path's reach (the row below)
            met = out_of_reach(r["soonest"], need, r["sooner"])
        ok &= report(
            f"--max-latency {bound:g}{' (the default)' if bound == default else ''}: candidates p50 / p99, "
            "confirmed within 2 samples, retracts per key; "
            f"keys' RMSE over the optimum's, median (p90) of {len(motions)} clips",
            f"{np.median(lat):.0f} / {p99:.0f} ms, {confirmed:.0%}, {r['retracts'] / r['keys']:.2f}; "
            f"{np.median(ratios):.3f} ({np.percentile(ratios, 90):.3f})",
            "p99 <= 100 ms, >= 80%; or out of reach, the curve" if bound == default else "",
            bound != default or met,
        )
        if bound == default:
            reach_row(r["soonest"], need, report, r["sooner"])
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
