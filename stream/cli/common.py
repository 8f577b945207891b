"""What every ``kfm`` command shares: one-line usage errors, typed flags, loading a motion, the
live processor's flags (their defaults are :class:`~stream.live.config.ProcessorConfig`'s)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from replay import Motion, load_motion
from replay.formats.asfamc import AMC_DEFAULT_FPS
from replay.limits import MAX_FPS, MIN_FPS
from stream.live.config import ProcessorConfig

__all__ = [
    "DEFAULTS",
    "FPS",
    "NON_NEGATIVE",
    "PORT",
    "POSITIVE",
    "POSITIVE_INT",
    "SEED",
    "Parser",
    "UsageError",
    "add_commit_arg",
    "add_motion_args",
    "add_processor_args",
    "add_selector_args",
    "endpoint_hint",
    "load",
    "number_type",
    "processor_config",
]

#: The live processor's defaults, which the flags show and use (one place: ProcessorConfig).
DEFAULTS = ProcessorConfig()


class UsageError(Exception):
    """Bad input from the user: reported on one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (``kfm: error: argument -k: ...``) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"kfm: error: {message} (see {self.prog} --help)\n")


def number_type(kind, low=None, high=None, low_open=False, what=""):
    """An argparse type: a finite number of ``kind`` within [low, high] (low excluded if ``low_open``)."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, not {text!r}") from None
        if (
            (kind is float and not math.isfinite(value))
            or (low is not None and (value < low or (low_open and value == low)))
            or (high is not None and value > high)
        ):
            raise argparse.ArgumentTypeError(f"expected {what}, not {text!r}")
        return value

    return parse


POSITIVE_INT = number_type(int, 1, what="a whole number of at least 1")
POSITIVE = number_type(float, 0.0, low_open=True, what="a positive number")
NON_NEGATIVE = number_type(float, 0.0, what="0 or a positive number")
SEED = number_type(int, 0, 2**32 - 1, what="a whole number from 0 to 4294967295")
FRACTION = number_type(float, 0.0, 1.0, low_open=True, what="a fraction in (0, 1]")
PORT = number_type(int, 0, 65535, what="a port from 0 (any free one) to 65535")
FPS = number_type(float, MIN_FPS, MAX_FPS, what=f"a frame rate from {MIN_FPS:g} to {MAX_FPS:g} Hz")


def add_motion_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a .bvh file or an .amc trial")
    p.add_argument("--asf", metavar="PATH", help="skeleton of an .amc trial (default: the one .asf in its folder)")
    p.add_argument(
        "--fps",
        type=FPS,
        metavar="HZ",
        help=f"frame rate; AMC files carry none (default {AMC_DEFAULT_FPS:g}); for a BVH it overrides the file's",
    )


def load(args: argparse.Namespace) -> Motion:
    is_bvh = Path(args.file).suffix.lower() == ".bvh"
    if args.asf is not None and is_bvh:
        raise UsageError(f"--asf is for .amc trials; {args.file} is a BVH file, which holds its own skeleton")
    m = load_motion(args.file, asf=args.asf, fps=None if is_bvh else args.fps)
    if args.fps is not None and is_bvh:
        print(f"kfm: note: --fps {args.fps:g} overrides the file's {m.fps:g} fps", file=sys.stderr)
        m = dataclasses.replace(m, fps=args.fps)
    return m


def endpoint_hint(endpoint: str) -> str:
    """A hint for a ZeroMQ endpoint without its transport."""
    return "" if "://" in endpoint else f" (a ZeroMQ endpoint names its transport: tcp://{endpoint})"


def processor_config(args: argparse.Namespace):
    if args.max_latency >= ProcessorConfig.max_span:
        raise UsageError(
            f"--max-latency must be under {ProcessorConfig.max_span:g} s (the longest interval between "
            f"keys), not {args.max_latency:g}"
        )
    # every other limit is the flags' own type
    return ProcessorConfig(
        k=args.k,
        refit=args.refit,
        max_latency=args.max_latency,
        persist=args.persist,
        seed=args.seed,
        selector=args.selector,
        key_error=args.key_error,
        commit_rule=args.commit,
        candidates=args.candidates,
        candidate_delay=args.candidate_delay,
    )


def add_selector_args(p: argparse.ArgumentParser) -> None:
    from stream.live.processor import SELECTORS

    p.add_argument(
        "--selector",
        choices=SELECTORS,
        default="error",
        help="which frames become keyframes: 'error' (least reconstruction error, the default) or "
        "'thesis' (per cluster run, where the motion turns most)",
    )
    p.add_argument(
        "--key-error",
        type=POSITIVE,
        default=DEFAULTS.key_error,
        metavar="F",
        help=f"the error selector's price of a key, as a fraction of body height (default {DEFAULTS.key_error:g}; "
        "larger: fewer keys)",
    )
    add_commit_arg(p)


def add_commit_arg(p: argparse.ArgumentParser) -> None:
    from stream.live.keyer import COMMIT_RULES

    p.add_argument(
        "--commit",
        choices=COMMIT_RULES,
        default=DEFAULTS.commit_rule,
        help="the error selector's rule for which expected key to commit at its deadline: 'open' (the default: "
        "a path is charged for the time since its last key) or 'newest' (the earlier rule: the best path with a "
        "key at the newest frame)",
    )


def add_processor_args(p: argparse.ArgumentParser, shown: bool = True) -> None:
    """The live processor's model flags, which :func:`processor_config` reads: ``-k`` always,
    the others hidden from ``--help`` unless ``shown`` (kfm demo takes them without listing them)."""

    def say(text: str) -> str:
        return text if shown else argparse.SUPPRESS

    p.add_argument("-k", type=POSITIVE_INT, default=DEFAULTS.k, help=f"clusters per stream (default {DEFAULTS.k})")
    p.add_argument(
        "--refit",
        type=POSITIVE,
        default=DEFAULTS.refit,
        metavar="S",
        help=say(f"seconds of stream between model updates (default {DEFAULTS.refit:g})"),
    )
    p.add_argument(
        "--max-latency",
        type=POSITIVE,
        default=DEFAULTS.max_latency,
        metavar="S",
        help=say(f"longest wait for an event (default {DEFAULTS.max_latency:g})"),
    )
    p.add_argument(
        "--persist",
        type=POSITIVE_INT,
        default=DEFAULTS.persist,
        metavar="N",
        help=say(f"frames a cluster change must hold (default {DEFAULTS.persist})"),
    )
    p.add_argument(
        "--seed", type=SEED, default=DEFAULTS.seed, help=say(f"MiniBatchKMeans seed (default {DEFAULTS.seed})")
    )
    p.add_argument(
        "--candidates",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=say(
            "announce each expected key as a candidate (candidate.<stream>) before it is committed, then confirm "
            "or retract it (default on; the committed keys are the same either way)"
        ),
    )
    p.add_argument(
        "--candidate-delay",
        type=NON_NEGATIVE,
        default=DEFAULTS.candidate_delay,
        metavar="S",
        help=say(
            f"seconds an expected key must stay expected before it is announced (default {DEFAULTS.candidate_delay:g})"
        ),
    )
