"""``kfm evaluate PATH...``: every selector's keyframes against the exact optimum, over a whole
library in parallel (:mod:`stream.batch`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stream.cli.batching import add_batch_args, run_library
from stream.cli.common import (
    DEFAULT_RATIO,
    POSITIVE,
    UsageError,
    add_asf_fps_args,
    add_count_args,
    add_latency_args,
    method_name,
)
from stream.live.selector import ErrorParams

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from stream.evaluation.evaluate import METHODS

    p = sub.add_parser(
        "evaluate",
        help="keyframe quality of every selector against the exact optimum",
        description="Measure each method's keyframes on motion files: reconstruction error "
        "(linear interpolation between keys), coverage, and the ratio to the exact optimum "
        "with as many keys. The live methods (error, error-newest, thesis) run the live processor "
        "and pick their own count.",
    )
    p.add_argument(
        "paths",
        nargs="+",
        metavar="PATH",
        help="motion files, folders (searched for .bvh and .amc) or globs ('**' spans folders)",
    )
    add_count_args(p)
    add_asf_fps_args(p)
    p.add_argument(
        "--methods",
        nargs="+",
        metavar="NAME",
        help="some of: " + ", ".join(METHODS) + " (default all; optimal is always included)",
    )
    p.add_argument("--json", metavar="OUT", help="write every number as JSON ('-': to stdout, instead of the tables)")
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        help="also draw error against keyframe ratio (2.5, 5, 10, 20%%) per method (needs matplotlib)",
    )
    add_latency_args(p)  # the live methods' (error, error-newest, thesis)
    p.add_argument(
        "--latencies",
        nargs="+",
        type=POSITIVE,
        metavar="S",
        help="also run the stream methods at each of these --max-latency bounds (seconds) and summarise "
        "their ratio to the optimum per bound, e.g. --latencies 0.1 0.25 0.5 1",
    )
    p.add_argument(
        "--latency-plot",
        metavar="OUT.png",
        help="with --latencies: draw the ratio to the optimum against the bound, per stream method, with "
        "uniform keys as the reference (needs matplotlib)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="only the summary, not a table per clip")
    add_batch_args(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import argparse as _argparse

    from stream.batch.report import evaluation_of
    from stream.evaluation.evaluate import METHODS, PLOT_RATIOS
    from stream.evaluation.report import (
        COLUMNS,
        clip_table,
        latency_table,
        plot_curves,
        plot_latency,
        summary_table,
    )
    from stream.evaluation.results import ClipResult

    methods = []
    for spec in args.methods or [",".join(METHODS)]:
        for text in (m for m in spec.split(",") if m):
            try:
                name = method_name(text)
            except _argparse.ArgumentTypeError as e:
                raise UsageError(f"--methods: {e}") from None
            if name not in methods:
                methods.append(name)
    if "optimal" not in methods:
        methods.insert(0, "optimal")  # every ratio is to it
    if args.k is None and args.ratio is None:
        args.ratio = DEFAULT_RATIO
    if args.latency_plot and not args.latencies:
        raise UsageError("--latency-plot draws the --latencies runs: give --latencies S [S ...]")
    if args.plot or args.latency_plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("--plot needs matplotlib: pip install 'kfm[plot]' (make eval installs it)") from None
    for bound in [args.max_latency, *(args.latencies or ())]:
        if bound >= ErrorParams.max_span:
            raise UsageError(f"--max-latency must be under {ErrorParams.max_span:g} s, not {bound:g}")
    settings = {
        "k": args.k,
        "ratio": args.ratio,
        "methods": methods,
        "curve_ratios": list(PLOT_RATIOS) if args.plot else [],
        "max_latency": args.max_latency,
        "key_error": args.key_error,
    }
    for flag in ("asf", "fps"):  # only when given: a run without them hashes as before
        if getattr(args, flag) is not None:
            settings[flag] = getattr(args, flag)
    if args.latencies:  # only then: the settings of a run without them hash as before, so --out reuses it
        settings["latencies"] = sorted(set(args.latencies))

    tables: dict[str, str] = {}

    def on_clip(outcome) -> None:
        if outcome.error is not None:  # one clip's: the run goes on
            print(f"kfm: {outcome.error}", file=sys.stderr)
        elif not args.quiet and args.json != "-":  # with --json -, stdout is the JSON alone
            result = ClipResult.from_json(outcome.result)
            tables[result.file] = clip_table(result.file, result)

    batch = run_library(args, "evaluate", settings, on_clip)
    for file in sorted(tables):  # in one order whatever order they finished in, resumed or not
        print(tables[file], flush=True)
    run = evaluation_of(batch)
    if run.clips and args.json != "-":
        if not args.quiet:
            import textwrap

            print(textwrap.fill(f"({COLUMNS})", 100))
        print(summary_table(run.summary, len(run.clips)))
        if run.latency:
            print(latency_table(run.latency))
    if args.json:
        text = json.dumps(run.to_json(), indent=1)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    if args.plot and run.clips:
        plot_curves(run.clips, args.plot, title=f"{len(run.clips)} clips")
        print(f"kfm evaluate: wrote {args.plot}", file=sys.stderr)
    if args.latency_plot and run.latency:
        plot_latency(run.latency, args.latency_plot, title=f"{len(run.clips)} clips")
        print(f"kfm evaluate: wrote {args.latency_plot}", file=sys.stderr)
    return 2 if run.failed or not run.clips else 0
