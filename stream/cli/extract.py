"""``kfm extract PATH...``: the keyframes of a motion file by any method, as a table, JSON or a BVH of
key poses; of a whole library with ``--out DIR`` (in parallel, resumable: :mod:`stream.batch`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from replay import write_bvh
from stream.cli.batching import add_batch_args, batch_requested, run_library
from stream.cli.common import (
    DEFAULT_RATIO,
    UsageError,
    add_count_args,
    add_motion_args,
    add_seed_arg,
    key_count,
    load,
    method_name,
)
from stream.methods import keyframes_document
from stream.selection.clustering import FEATURES

__all__ = ["add_parser", "run"]

#: What a user gets without --method, and why (the help says it).
DEFAULT_METHOD = "optimal"


def add_parser(sub: argparse._SubParsersAction) -> None:
    from stream.methods import REGISTRY

    p = sub.add_parser(
        "extract",
        help="the keyframes of a motion file (the exact optimum by default, the thesis' rule by --method)",
        description="Pick keyframes with a method: by default the exact k frames that rebuild the motion best "
        "by interpolating between them (optimal); thesis-lri is the thesis' rule (features, PCA to 95% of "
        "the variance, K-means, in each cluster the frame where the motion turns most).",
    )
    add_motion_args(p)
    p.add_argument("more", nargs="*", metavar="PATH", help="more files, folders or globs: a library run")
    p.add_argument(
        "--method",
        type=method_name,
        default=DEFAULT_METHOD,
        metavar="NAME",
        help=f"one of {', '.join(REGISTRY)} (default {DEFAULT_METHOD}: the keys that rebuild the motion best, "
        "measured by kfm evaluate; the thesis' rule is 2.5 times its error and worse than evenly spaced keys; "
        "the live ones, error and thesis, choose their own count)",
    )
    add_count_args(p)
    p.add_argument("--features", choices=FEATURES, help=argparse.SUPPRESS)  # the earlier flag: --method thesis-F
    add_seed_arg(p)  # the thesis methods'; the live ones, error and thesis, take the live processor's defaults
    p.add_argument(
        "--ends",
        action="store_true",
        help="the first and last frame are keys (as kfm export keys them): the optimum with both held, "
        "or another method's keys and the two ends",
    )
    p.add_argument("--json", metavar="OUT", help="write the keyframes as JSON ('-' for stdout)")
    p.add_argument("--poses-bvh", metavar="OUT", help="write the key poses as a BVH, one frame per keyframe")
    add_batch_args(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from stream.batch.library import is_glob

    if args.more or batch_requested(args) or Path(args.file).is_dir() or is_glob(args.file):
        return run_many(args)
    from stream.methods import get

    _earlier_features(args)
    m = load(args)
    method = args.method
    k = key_count(args, m.n_frames, args.file)
    try:
        doc = keyframes_document(m, method, k, seed=args.seed, file=str(args.file), ends=args.ends)
    except ValueError as e:
        raise UsageError(f"{args.file}: {e}") from None
    keys = doc["keyframes"]
    if args.json != "-":  # with --json -, stdout is the JSON alone
        count = f"{len(keys)} keys (its own count)" if get(method).live else f"k={len(keys)}"
        detail = (
            f", {doc['features']} features, PCA {doc['pca_dims']} dims (95% of the variance)"
            if "pca_dims" in doc
            else ""
        )
        print(f"{Path(args.file).name}: {m.n_frames} frames at {m.fps:g} fps; {method}{detail}, {count}")
        thesis = "cluster" in (keys[0] if keys else {})
        print(f"{'seq':>7} {'time (s)':>9}" + (f" {'cluster':>8} {'size':>6} {'score':>7}" if thesis else ""))
        for key in keys:
            row = f"{key['seq']:>7} {key['time']:>9.3f}"
            if thesis:
                score = "-" if key["score"] is None or math.isnan(key["score"]) else f"{key['score']:.3f}"
                row += f" {key['cluster']:>8} {key['cluster_size']:>6} {score:>7}"
            print(row)
    if args.json:
        text = json.dumps(doc, indent=2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    if args.poses_bvh:
        import numpy as np

        write_bvh(args.poses_bvh, m, frames=np.array([key["seq"] for key in keys], dtype=np.intp))
    return 0


def _earlier_features(args: argparse.Namespace) -> None:
    """``--features F`` (before --method, the thesis pipeline was all extract did) is ``--method thesis-F``."""
    from stream.cli.common import note_once

    if args.features is not None:
        args.method = f"thesis-{args.features}"
        note_once(f"--features {args.features} is now --method thesis-{args.features}")


def run_many(args: argparse.Namespace) -> int:
    """A library: every clip of the paths, a line each as it finishes, ``--out`` written."""
    _earlier_features(args)
    for flag, value in (("--json", args.json), ("--poses-bvh", args.poses_bvh)):
        if value is not None:
            raise UsageError(f"{flag} is for one file; for a library, --out DIR holds a JSON per clip")
    args.paths = [args.file, *args.more]
    settings = {
        "k": args.k,
        "ratio": None if args.k is not None else (args.ratio or DEFAULT_RATIO),
        "method": args.method,
        "seed": args.seed,
        "asf": args.asf,
        "fps": args.fps,
    }
    if args.ends:  # only when given: a run without it hashes as before, so --out reuses it
        settings["ends"] = True

    def on_clip(outcome) -> None:
        if outcome.error is not None:
            print(f"kfm: {outcome.error}", file=sys.stderr)
            return
        r = outcome.result
        keys = " ".join(str(k["seq"]) for k in r["keyframes"])
        dims = f" (PCA {r['pca_dims']} dims)" if "pca_dims" in r else ""
        print(f"{r['file']}: {r['frames']} frames, {r['method']} keyframes {keys}{dims}", flush=True)

    batch = run_library(args, "extract", settings, on_clip)
    return 2 if batch.failed or not batch.outcomes else 0
