"""The live selectors over the shared set at every delay bound: each clip, each selector, ``--max-latency``
0.05 to 2 s in steps of 0.05 and the least bound the clip's rate allows, fed in one batch as
``kfm evaluate`` feeds them. A run passes when it raises nothing and every key's event comes within the
bound (``latency_frames <= floor(bound x fps)``); a bound below the least is refused
(:class:`~stream.live.selector.LatencyError`), and that is counted apart, not as a failure.

    python tests/sweep.py [--jobs N] [--step S] [--max S] [FILE ...]   # default: every shared clip

prints one line per failure and a summary line; exit 1 if any run failed. ``tests/test_sweep.py``
runs it (slow).
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from stream.live.config import ProcessorConfig  # noqa: E402
from stream.live.selector import LIVE_SELECTORS, params_of  # noqa: E402


@dataclass(frozen=True)
class Outcome:
    """One clip's runs with one selector: bounds tried, refused (below the least) and failed
    (``failures``: one line each, naming the bound and the error)."""

    clip: str
    selector: str
    runs: int
    refused: int
    failures: tuple[str, ...]


def bounds(fps: float, selector: str, step: float = 0.05, top: float = 2.0) -> list[float]:
    """The bounds a clip at ``fps`` is swept over: ``step`` to ``top`` by ``step``, and the least
    bound the selector keeps at that rate (its least frame count over the rate)."""
    config = ProcessorConfig(selector=params_of(selector))
    least = config.kind.least_latency(config.selector, fps, config.model.k) / fps
    grid = [round(step * i, 6) for i in range(1, int(round(top / step)) + 1)]
    return sorted(set(grid) | {least})


def sweep_clip(path: str, selector: str, step: float = 0.05, top: float = 2.0) -> Outcome:
    """Every bound on one clip with one selector (the processor's events, checked)."""
    from replay.formats.load import load_motion
    from stream.live.events import KeyframeEvent
    from stream.live.processor import KeyframeProcessor
    from stream.live.selector import LatencyError

    motion = load_motion(path)
    failures: list[str] = []
    runs = refused = 0
    for bound in bounds(motion.fps, selector, step, top):
        runs += 1
        config = ProcessorConfig(selector=params_of(selector), max_latency=bound)
        try:
            proc = KeyframeProcessor(motion.skeleton, motion.fps, config=config)
        except LatencyError:
            refused += 1
            continue
        try:
            events = proc.learn_many(motion.positions) + proc.flush()
        except Exception as e:  # a failure to report, whatever it is
            tb = traceback.extract_tb(e.__traceback__)[-1]
            where = f"{Path(tb.filename).name}:{tb.lineno}"
            failures.append(f"{path} --selector {selector} --max-latency {bound:g}: {type(e).__name__} at {where}: {e}")
            continue
        limit = int(bound * motion.fps + 1e-9)
        late = [e for e in events if isinstance(e, KeyframeEvent) and e.latency_frames > limit]
        keys = [e.seq for e in events if isinstance(e, KeyframeEvent)]
        if late:
            failures.append(
                f"{path} --selector {selector} --max-latency {bound:g}: key {late[0].seq} "
                f"{late[0].latency_frames} frames late, over {limit}"
            )
        elif not keys or keys != sorted(set(keys)):
            failures.append(f"{path} --selector {selector} --max-latency {bound:g}: keys not increasing: {keys}")
    return Outcome(str(path), selector, runs, refused, tuple(failures))


def sweep(paths: list[str], jobs: int = 2, step: float = 0.05, top: float = 2.0) -> list[Outcome]:
    """Every clip with every live selector, on ``jobs`` processes."""
    work = [(str(p), s) for p in paths for s in LIVE_SELECTORS]
    if jobs <= 1:
        return [sweep_clip(p, s, step, top) for p, s in work]
    with ProcessPoolExecutor(jobs) as pool:
        futures = [pool.submit(sweep_clip, p, s, step, top) for p, s in work]
        return [f.result() for f in futures]


def main(argv: list[str] | None = None) -> int:
    from tests.conftest import ALL_FILES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="clips (default: every shared clip)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--step", type=float, default=0.05)
    ap.add_argument("--max", type=float, default=2.0, dest="top")
    args = ap.parse_args(argv)
    paths = args.files or [str(p) for p in ALL_FILES]
    if not paths:
        print("sweep: no clips (the shared set is not there: KFM_DATA=/path/to/data)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    outcomes = sweep(paths, args.jobs, args.step, args.top)
    failures = [f for o in outcomes for f in o.failures]
    for f in failures:
        print(f)
    runs = sum(o.runs for o in outcomes)
    refused = sum(o.refused for o in outcomes)
    selectors = sorted({o.selector for o in outcomes})
    print(
        f"sweep: {len(paths)} clips x {len(selectors)} selectors ({', '.join(selectors)}), {runs} runs "
        f"(bounds {args.step:g} to {args.top:g} s by {args.step:g} and the least): {len(failures)} failed, "
        f"{refused} refused below the least bound, in {time.perf_counter() - t0:.0f} s"
    )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
