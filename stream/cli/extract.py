"""``kfm extract PATH...``: the thesis' keyframes of a motion file, as a table, JSON or a BVH of key
poses; of a whole library with ``--out DIR`` (in parallel, resumable: :mod:`stream.batch`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from replay import write_bvh
from stream.cli.batching import add_batch_args, batch_requested, run_library
from stream.cli.common import POSITIVE_INT, SEED, UsageError, add_motion_args, load
from stream.selection.clustering import FEATURES, extract_keyframes

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "extract",
        help="the thesis' keyframes of a motion file",
        description="Pick k keyframes: features, standardise, PCA to 95% of the variance, "
        "K-means, and in each cluster the frame where the motion turns most.",
    )
    add_motion_args(p)
    p.add_argument("more", nargs="*", metavar="PATH", help="more files, folders or globs: a library run")
    p.add_argument("-k", type=POSITIVE_INT, default=5, help="number of keyframes (clusters), default 5")
    p.add_argument("--features", choices=FEATURES, default="lri", help="pose features, default lri")
    p.add_argument("--seed", type=SEED, default=0, help="K-means seed, default 0")
    p.add_argument("--json", metavar="OUT", help="write the keyframes as JSON ('-' for stdout)")
    p.add_argument("--poses-bvh", metavar="OUT", help="write the key poses as a BVH, one frame per keyframe")
    add_batch_args(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from stream.batch.library import is_glob

    if args.more or batch_requested(args) or Path(args.file).is_dir() or is_glob(args.file):
        return run_many(args)
    m = load(args)
    if args.k > m.n_frames:
        raise UsageError(f"{args.file}: -k {args.k} is more than its {m.n_frames} frames")
    try:
        result = extract_keyframes(m, k=args.k, features=args.features, seed=args.seed)
    except ValueError as e:
        raise UsageError(f"{args.file}: {e}") from None
    if args.json != "-":  # with --json -, stdout is the JSON alone
        print(
            f"{Path(args.file).name}: {m.n_frames} frames at {m.fps:g} fps; {args.features} features, "
            f"PCA {result.pca_dims} dims (95% of the variance), k={args.k}"
        )
        print(f"{'index':>7} {'time (s)':>9} {'cluster':>8} {'size':>6} {'score':>7}")
        for i, t, c, n, sc in zip(result.indices, result.times, result.clusters, result.cluster_sizes, result.scores):
            score = "-" if math.isnan(sc) else f"{sc:.3f}"
            print(f"{i:>7} {t:>9.3f} {c:>8} {n:>6} {score:>7}")
    if args.json:
        doc = json.dumps(result.to_json(str(args.file), m), indent=2)
        if args.json == "-":
            print(doc)
        else:
            Path(args.json).write_text(doc + "\n")
    if args.poses_bvh:
        write_bvh(args.poses_bvh, m, frames=result.indices)
    return 0


def run_many(args: argparse.Namespace) -> int:
    """A library: every clip of the paths, a line each as it finishes, ``--out`` written."""
    for flag, value in (
        ("--json", args.json),
        ("--poses-bvh", args.poses_bvh),
        ("--asf", args.asf),
        ("--fps", args.fps),
    ):
        if value is not None:
            raise UsageError(f"{flag} is for one file; for a library, --out DIR holds a JSON per clip")
    args.paths = [args.file, *args.more]
    settings = {"k": args.k, "features": args.features, "seed": args.seed}

    def on_clip(outcome) -> None:
        if outcome.error is not None:
            print(f"kfm: error: {outcome.error}", file=sys.stderr)
            return
        r = outcome.result
        keys = " ".join(str(k["index"]) for k in r["keyframes"])
        print(f"{r['file']}: {r['frames']} frames, keyframes {keys} (PCA {r['pca_dims']} dims)", flush=True)

    batch = run_library(args, "extract", settings, on_clip)
    return 2 if batch.failed or not batch.outcomes else 0
