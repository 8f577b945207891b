"""The ``kfm`` command line: ``kfm info`` and ``kfm extract``.

Bad input (a malformed file, an impossible ``-k``) prints one line,
``kfm: error: FILE:LINE: reason``, on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from replay import MocapFormatError, Motion, load_motion, write_bvh
from replay.asfamc import AMC_DEFAULT_FPS

from . import __version__
from .thesis import FEATURES, Keyframes, extract_keyframes

__all__ = ["main"]


class UsageError(Exception):
    """Bad input from the user: reported on one line, exit status 2."""


def _add_motion_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a .bvh file or an .amc trial")
    p.add_argument("--asf", metavar="PATH", help="skeleton of an .amc trial (default: the one .asf in its folder)")
    p.add_argument(
        "--fps",
        type=float,
        metavar="HZ",
        help=f"frame rate; AMC files carry none (default {AMC_DEFAULT_FPS:g}), BVH files have their own",
    )


def _load(args: argparse.Namespace) -> Motion:
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise UsageError(f"--fps must be positive, not {args.fps:g}")
    return load_motion(args.file, asf=args.asf, fps=args.fps)


def _info(args: argparse.Namespace) -> int:
    m = _load(args)
    s = m.skeleton
    ends = int(s.end_site.sum())
    guessed = ", guessed from the body height" if m.unit_guessed else ""
    rows = [
        ("file", str(args.file)),
        ("joints", f"{s.n_joints} ({s.n_joints - ends} with channels, {ends} end sites)"),
        ("frames", str(m.n_frames)),
        ("fps", f"{m.fps:g}"),
        ("duration", f"{m.duration:.3f} s"),
        ("units", f"{m.unit} ({m.metres_per_unit:.6g} m per unit{guessed})"),
        ("height", f"{m.height:.4g} units = {m.height * m.metres_per_unit:.3f} m (along the bones)"),
        ("root", s.names[0]),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    return 0


def keyframes_json(path: str, motion: Motion, result: Keyframes, seed: int) -> dict:
    """The ``--json`` document of ``kfm extract``."""

    def number(x: float) -> float | None:
        return None if math.isnan(x) else round(float(x), 6)

    return {
        "file": path,
        "frames": motion.n_frames,
        "fps": motion.fps,
        "features": result.features,
        "k": result.k,
        "seed": seed,
        "pca_dims": result.pca_dims,
        "unit": motion.unit,
        "keyframes": [
            {
                "index": int(i),
                "time": round(float(t), 6),
                "cluster": int(c),
                "cluster_size": int(n),
                "score": number(sc),
            }
            for i, t, c, n, sc in zip(result.indices, result.times, result.clusters, result.cluster_sizes, result.scores)
        ],
    }


def _extract(args: argparse.Namespace) -> int:
    if args.k < 1:
        raise UsageError(f"-k must be at least 1, not {args.k}")
    m = _load(args)
    if args.k > m.n_frames:
        raise UsageError(f"{args.file}: -k {args.k} is more than its {m.n_frames} frames")
    try:
        result = extract_keyframes(m, k=args.k, features=args.features, seed=args.seed)
    except ValueError as e:
        raise UsageError(f"{args.file}: {e}") from None
    print(
        f"{Path(args.file).name}: {m.n_frames} frames at {m.fps:g} fps; {args.features} features, "
        f"PCA {result.pca_dims} dims (95% of the variance), k={args.k}"
    )
    print(f"{'index':>7} {'time (s)':>9} {'cluster':>8} {'size':>6} {'score':>7}")
    for i, t, c, n, sc in zip(result.indices, result.times, result.clusters, result.cluster_sizes, result.scores):
        score = "-" if math.isnan(sc) else f"{sc:.3f}"
        print(f"{i:>7} {t:>9.3f} {c:>8} {n:>6} {score:>7}")
    if args.json:
        doc = json.dumps(keyframes_json(str(args.file), m, result, args.seed), indent=2)
        if args.json == "-":
            print(doc)
        else:
            Path(args.json).write_text(doc + "\n")
    if args.poses_bvh:
        write_bvh(args.poses_bvh, m, frames=result.indices)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kfm",
        description="Keyframes of skeletal motion: LRI coordinates, PCA and K-means (the thesis method).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("info", help="joints, frames, fps, units, body height, duration of a motion file",
                       description="Print what a motion file holds.")
    _add_motion_args(p)
    p.set_defaults(run=_info)

    p = sub.add_parser("extract", help="the thesis' keyframes of a motion file",
                       description="Pick k keyframes: features, standardise, PCA to 95% of the variance, "
                       "K-means, and in each cluster the frame where the motion turns most.")
    _add_motion_args(p)
    p.add_argument("-k", type=int, default=5, help="number of keyframes (clusters), default 5")
    p.add_argument("--features", choices=FEATURES, default="lri", help="pose features, default lri")
    p.add_argument("--seed", type=int, default=0, help="K-means seed, default 0")
    p.add_argument("--json", metavar="OUT", help="write the keyframes as JSON ('-' for stdout)")
    p.add_argument("--poses-bvh", metavar="OUT", help="write the key poses as a BVH, one frame per keyframe")
    p.set_defaults(run=_extract)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (MocapFormatError, UsageError) as e:
        print(f"kfm: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        print(f"kfm: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
