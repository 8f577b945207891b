"""``kfm compare FILE``: a Rerun recording of the motion between its LRI and Cartesian keyframes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from stream.cli.common import POSITIVE_INT, UsageError, add_count_args, add_motion_args, add_seed_arg, key_count, load
from stream.cli.viewing import RERUN_HELP, close_rerun, open_viewer, rerun_mode
from stream.selection.clustering import extract_keyframes

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="a Rerun recording: the motion between its LRI and Cartesian keyframes",
        description="Extract LRI and Cartesian keyframes and show them flanking the original motion, "
        "looping, as in the thesis' survey (LRI left, Cartesian right).",
    )
    add_motion_args(p)
    add_count_args(p)  # per set
    add_seed_arg(p)
    p.add_argument("--loops", type=POSITIVE_INT, default=2, help="passes over the motion, default 2")
    p.add_argument("--rerun", nargs="+", metavar="MODE", help=f"{RERUN_HELP} (default: save FILE_compare.rrd)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from stream.view.compare import log_comparison
    from stream.view.viewer import open_hint

    m = load(args)
    k = key_count(args, m.n_frames, args.file)
    try:
        lri = extract_keyframes(m, k=k, features="lri", seed=args.seed)
        cart = extract_keyframes(m, k=k, features="cartesian", seed=args.seed)
    except ValueError as e:
        raise UsageError(f"{args.file}: {e}") from None
    # in the current folder: the motion's own folder may be read-only (a shared data set)
    mode, arg = rerun_mode(args.rerun, default=("save", f"{Path(args.file).stem}_compare.rrd"))
    if mode == "none":
        raise UsageError("kfm compare needs a Rerun output (spawn, save PATH, serve or connect)")
    # its own application id: a viewer keeps one active blueprint per application
    rec, where = open_viewer(mode, arg, required=True, application_id="kfm compare")
    log_comparison(rec, m, lri, cart, loops=args.loops)
    close_rerun(rec)
    print(f"LRI keyframes:       {' '.join(map(str, lri.indices))} (PCA {lri.pca_dims} dims)")
    print(f"Cartesian keyframes: {' '.join(map(str, cart.indices))} (PCA {cart.pca_dims} dims)")
    if mode == "save":
        print(f"kfm compare: saved {arg}; {open_hint(str(arg))}", file=sys.stderr)
    return 0
