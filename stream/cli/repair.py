"""``kfm repair FILE.bvh``: a recording cut short (the monitor killed) made readable again."""

from __future__ import annotations

import argparse

from stream.cli.common import UsageError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "repair",
        help="fix the frame count of a recording cut short (kfm monitor --record, then killed)",
        description="Set a recorded BVH's Frames: count to its whole data lines and cut a partial last line: "
        "what a monitor killed between writing its frames and updating the count leaves behind.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.bvh")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from replay.formats.bvh import repair_bvh

    for f in args.files:
        try:
            old, new = repair_bvh(f)
        except ValueError as e:
            raise UsageError(str(e)) from None
        print(f"{f}: {new} frames" + ("" if old == new else f" (the count said {old})"))
    return 0
