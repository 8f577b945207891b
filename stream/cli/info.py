"""``kfm info FILE``: what a motion file holds."""

from __future__ import annotations

import argparse

from stream.cli.common import add_motion_args, load

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "info",
        help="joints, frames, fps, units, body height, duration of a motion file",
        description="Print what a motion file holds.",
    )
    add_motion_args(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    m = load(args)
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
