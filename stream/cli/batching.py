"""The library flags of ``kfm extract`` and ``kfm evaluate`` (``--out``, ``--jobs``,
``--scheduler``, ``--force``) and the run they start: clips found, the bar, the output folder
written, one closing line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stream.cli.common import POSITIVE_INT, UsageError

__all__ = ["add_batch_args", "batch_requested", "run_library"]


def add_batch_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write one result JSON per clip as each finishes, a summary.json and a results.csv; "
        "a later run with the same DIR reuses the results of unchanged clips and settings",
    )
    p.add_argument(
        "--jobs",
        type=POSITIVE_INT,
        metavar="N",
        help="clips in parallel on a local dask cluster of N processes (default: this machine's cores; "
        "1: one after the other in this process)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on an existing dask cluster instead (its workers read the clips by path)",
    )
    p.add_argument("--force", action="store_true", help="with --out: redo clips whose result is there")


def batch_requested(args: argparse.Namespace) -> bool:
    """Whether a library flag was given."""
    return args.out is not None or args.jobs is not None or args.scheduler is not None or args.force


def run_library(
    args: argparse.Namespace,
    kind: str,
    settings: dict[str, Any],
    on_outcome: Callable[[Any], None],
):
    """Find the clips of ``args.paths``, run ``kind`` on them, write the output folder; returns the
    :class:`~stream.batch.engine.BatchRun`. Bad paths, folders, schedulers: UsageError."""
    from stream.batch.engine import default_jobs, run_batch
    from stream.batch.library import find_clips
    from stream.batch.progress import ProgressBar
    from stream.batch.report import summary_of, table_of

    if args.force and args.out is None:
        raise UsageError("--force redoes the results in --out DIR; name the folder")
    try:
        clips = find_clips(args.paths)
    except ValueError as e:
        raise UsageError(str(e)) from None
    jobs = args.jobs if args.jobs is not None else default_jobs()
    bar = ProgressBar(len(clips), label=f"kfm {kind}")
    try:
        run = run_batch(
            kind,
            clips,
            settings,
            out=Path(args.out) if args.out is not None else None,
            jobs=jobs,
            scheduler=args.scheduler,
            force=args.force,
            on_outcome=on_outcome,
            progress=bar,
        )
    except ValueError as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        bar.close()
        done = f"after {bar.done} of {len(clips)} clips"
        if args.out is not None:
            print(
                f"kfm {kind}: interrupted {done}; their results are in {args.out}/clips, and the same command "
                "again resumes from them",
                file=sys.stderr,
            )
        else:
            print(
                f"kfm {kind}: interrupted {done}; nothing was kept (with --out DIR each result is kept as it "
                "finishes, and a rerun resumes)",
                file=sys.stderr,
            )
        raise
    finally:
        bar.close()
    wrote = ""
    if run.store is not None:
        try:
            summary = run.store.write_summary(summary_of(run))
            table = run.store.write_table(*table_of(run))
        except OSError as e:
            raise UsageError(f"--out {args.out}: cannot write the summary ({e.strerror or e})") from None
        wrote = f"; wrote {summary} and {table}"
    c = run.counts
    print(
        f"kfm {kind}: {c['clips']} clip{'s' * (c['clips'] != 1)}: {c['computed']} computed, {c['reused']} reused, "
        f"{c['failed']} failed, "
        f"in {run.seconds:.1f} s on {run.engine}{wrote}",
        file=sys.stderr,
    )
    return run
