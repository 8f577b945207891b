"""What every ``kfm`` command shares: one-line usage errors, typed flags, loading a motion, the
live processor's flags (their defaults are :data:`~stream.live.config.CLI_DEFAULTS`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from replay import Motion, load_motion
from replay.formats.asfamc import AMC_DEFAULT_FPS
from replay.limits import MAX_FPS, MIN_FPS
from stream.live.config import CLI_DEFAULTS, CandidateConfig, ProcessorConfig
from stream.live.selector import ErrorParams, SelectorParams, ThesisParams

__all__ = [
    "POSE_FIELDS",
    "event_line",
    "DEFAULTS",
    "FPS",
    "NON_NEGATIVE",
    "PORT",
    "POSITIVE",
    "POSITIVE_INT",
    "SEED",
    "Parser",
    "UsageError",
    "DEFAULT_RATIO",
    "HELP",
    "SPEED_HELP",
    "add_asf_fps_args",
    "add_commit_arg",
    "add_count_args",
    "add_latency_args",
    "add_seed_arg",
    "add_motion_args",
    "add_processor_args",
    "add_selector_args",
    "endpoint_hint",
    "key_count",
    "load",
    "method_name",
    "note_once",
    "number_type",
    "processor_config",
    "udp_address",
    "zmq_endpoint",
]

#: The live processor's defaults, which the flags show and use (one place: the command line's
#: config, stream.live.config.CLI_DEFAULTS, and each selector's parameters).
DEFAULTS = CLI_DEFAULTS
MODEL_DEFAULTS = DEFAULTS.model
CANDIDATE_DEFAULTS = DEFAULTS.candidates or CandidateConfig()  # --candidate-delay's, whether they are on or not
ERROR_DEFAULTS = ErrorParams()
THESIS_DEFAULTS = ThesisParams()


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
    add_asf_fps_args(p)


def add_asf_fps_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--asf", metavar="PATH", help=HELP["asf"])
    p.add_argument("--fps", type=FPS, metavar="HZ", help=HELP["fps"])


def load(args: argparse.Namespace) -> Motion:
    is_bvh = Path(args.file).suffix.lower() == ".bvh"
    if args.asf is not None and is_bvh:
        raise UsageError(f"--asf is for .amc trials; {args.file} is a BVH file, which holds its own skeleton")
    m = load_motion(args.file, asf=args.asf, fps=None if is_bvh else args.fps)
    if args.fps is not None and is_bvh:
        print(f"kfm: note: --fps {args.fps:g} overrides the file's {m.fps:g} fps", file=sys.stderr)
        m = dataclasses.replace(m, fps=args.fps)
    return m


#: The fields of an event that hold a whole pose: (J, 3) positions and (J, 4) local rotations.
POSE_FIELDS = ("pose", "pose_rotations")


def event_line(doc: dict, pose: bool = False) -> str:
    """An event's JSON object as one line, without its pose fields unless ``pose``: a CMU clip's
    are 38 positions and 38 quaternions, which bury the fields a reader looks for."""
    if not pose:
        doc = {k: v for k, v in doc.items() if k not in POSE_FIELDS}
    return json.dumps(doc)


def endpoint_hint(endpoint: str) -> str:
    """A hint for a ZeroMQ endpoint that is neither HOST:PORT nor a transport's URL."""
    return "" if "://" in endpoint else " (an endpoint is HOST:PORT, or a ZeroMQ URL such as tcp://HOST:PORT)"


def zmq_endpoint(text: str) -> str:
    """An argparse type: ``HOST:PORT`` (``tcp://`` optional, as OSC and VMC take it) or a ZeroMQ URL
    (``tcp://``, ``ipc://``, ``inproc://``) -> the URL; ``''`` stays ``''`` (none)."""
    if not text or "://" in text:
        return text
    host, _, port = text.rpartition(":")
    if not (port.isascii() and port.isdigit()) or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT or a ZeroMQ URL, not {text!r}")
    return f"tcp://{host or '127.0.0.1'}:{int(port)}"


def udp_address(text: str) -> tuple[str | None, int]:
    """An argparse type: ``[HOST:]PORT`` to listen on -> (host or None: the default, port)."""
    host, _, port = text.rpartition(":")
    value = PORT(port)
    return (host or None), value


_NOTED: set[str] = set()


def note_once(line: str) -> None:
    """``kfm: note: LINE`` on stderr, the first time only."""
    if line not in _NOTED:
        _NOTED.add(line)
        print(f"kfm: note: {line}", file=sys.stderr)


def method_name(text: str) -> str:
    """An argparse type: a registered method (:data:`stream.methods.REGISTRY`); an earlier name is
    taken and mapped, saying so once."""
    from stream.methods import ALIASES, canonical

    try:
        name = canonical(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    if text in ALIASES:
        note_once(f"method {text!r} is now called {name!r}, as kfm monitor --selector names it")
    return name


#: The shared flags' help, word for word in every command that takes them (a test checks).
HELP = {
    "max-latency": "keyframe events at most S seconds after their frame, in whole frames "
    f"(default {DEFAULTS.max_latency:g})",
    "key-error": "the error selector's price of a key, a fraction of body height "
    f"(default {ERROR_DEFAULTS.key_error:g}; larger: fewer keys)",
    "seed": "the K-means seed (default 0)",
    "asf": "the skeleton of .amc trials (default: the one .asf in a trial's folder)",
    "fps": f"the frame rate of .amc trials, which carry none (default {AMC_DEFAULT_FPS:g}); for a BVH, instead of "
    "the file's",
}


def add_latency_args(p: argparse.ArgumentParser, help_max_latency: str | None = None) -> None:
    """``--max-latency`` and ``--key-error``, as every command that runs the live processor takes them."""
    p.add_argument(
        "--max-latency",
        type=POSITIVE,
        default=DEFAULTS.max_latency,
        metavar="S",
        help=HELP["max-latency"] if help_max_latency is None else help_max_latency,
    )
    p.add_argument("--key-error", type=POSITIVE, default=ERROR_DEFAULTS.key_error, metavar="F", help=HELP["key-error"])


def add_seed_arg(p: argparse.ArgumentParser, shown: bool = True) -> None:
    p.add_argument("--seed", type=SEED, default=MODEL_DEFAULTS.seed, help=HELP["seed"] if shown else argparse.SUPPRESS)


SPEED_HELP = "time scale: 2 plays twice as fast, 0 as fast as possible"

#: Keyframes per clip when neither -k nor --ratio is given: 5% of its frames (at least 2), in every command.
DEFAULT_RATIO = 0.05


def add_count_args(p: argparse.ArgumentParser, what: str = "keyframes per clip") -> None:
    """``-k K`` and ``--ratio R``, which every command that picks keys takes alike."""
    count = p.add_mutually_exclusive_group()
    count.add_argument("-k", type=POSITIVE_INT, help=f"{what} (default: --ratio {DEFAULT_RATIO:g})")
    count.add_argument(
        "--ratio",
        type=FRACTION,
        metavar="R",
        help=f"{what} as a fraction of each clip's frames, at least 2 (default {DEFAULT_RATIO:g})",
    )


def key_count(args: argparse.Namespace, n_frames: int, where: str) -> int:
    """The keyframes ``-k``/``--ratio`` ask for on a clip of ``n_frames``; UsageError for more than it has."""
    if args.k is not None:
        if args.k > n_frames:
            raise UsageError(f"{where}: -k {args.k} is more than its {n_frames} frames")
        return args.k
    return int(min(n_frames, max(2, round((args.ratio or DEFAULT_RATIO) * n_frames))))


def processor_config(args: argparse.Namespace):
    if args.max_latency >= ErrorParams.max_span:
        raise UsageError(
            f"--max-latency must be under {ErrorParams.max_span:g} s (the longest interval between "
            f"keys), not {args.max_latency:g}"
        )
    clusters = args.clusters
    if getattr(args, "k_clusters", None) is not None:  # -k elsewhere counts keyframes: here it was the clusters
        note_once(f"-k {args.k_clusters} is --clusters {args.k_clusters} here (K-means clusters, not keyframes)")
        clusters = args.k_clusters
    # the chosen selector's own flags; every other limit is the flags' own type
    params: SelectorParams = (
        ThesisParams(persist=args.persist)
        if args.selector == "thesis"
        else ErrorParams(key_error=args.key_error, commit_rule=args.commit)
    )
    return ProcessorConfig(
        model=dataclasses.replace(MODEL_DEFAULTS, k=clusters, refit=args.refit, seed=args.seed),
        selector=params,
        candidates=CandidateConfig(args.candidate_delay) if args.candidates else None,
        max_latency=args.max_latency,
    )


def add_selector_args(p: argparse.ArgumentParser) -> None:
    from stream.live.processor import SELECTORS

    p.add_argument(
        "--selector",
        choices=SELECTORS,
        default=DEFAULTS.selector.name,
        help="which frames become keyframes: 'error' (least reconstruction error, the default) or "
        "'thesis' (per cluster run, where the motion turns most)",
    )
    p.add_argument("--key-error", type=POSITIVE, default=ERROR_DEFAULTS.key_error, metavar="F", help=HELP["key-error"])
    add_commit_arg(p)


def add_commit_arg(p: argparse.ArgumentParser) -> None:
    from stream.live.keyer import COMMIT_RULES

    p.add_argument(
        "--commit",
        choices=COMMIT_RULES,
        default=ERROR_DEFAULTS.commit_rule,
        help="the error selector's rule for which expected key to commit at its deadline: 'open' (the default: "
        "a path is charged for the time since its last key) or 'newest' (the earlier rule: the best path with a "
        "key at the newest frame)",
    )


def add_processor_args(p: argparse.ArgumentParser, shown: bool = True) -> None:
    """The live processor's model flags, which :func:`processor_config` reads: ``--clusters`` always,
    the others hidden from ``--help`` unless ``shown`` (kfm demo takes them without listing them)."""

    def say(text: str) -> str:
        return text if shown else argparse.SUPPRESS

    p.add_argument(
        "--clusters",
        type=POSITIVE_INT,
        default=MODEL_DEFAULTS.k,
        metavar="K",
        help=f"K-means clusters per stream, which label every frame and key (default {MODEL_DEFAULTS.k})",
    )
    p.add_argument("-k", type=POSITIVE_INT, dest="k_clusters", help=argparse.SUPPRESS)  # the earlier spelling
    p.add_argument(
        "--refit",
        type=POSITIVE,
        default=MODEL_DEFAULTS.refit,
        metavar="S",
        help=say(f"seconds of stream between model updates (default {MODEL_DEFAULTS.refit:g})"),
    )
    p.add_argument(
        "--max-latency", type=POSITIVE, default=DEFAULTS.max_latency, metavar="S", help=say(HELP["max-latency"])
    )
    p.add_argument(
        "--persist",
        type=POSITIVE_INT,
        default=THESIS_DEFAULTS.persist,
        metavar="N",
        help=say(f"frames a cluster change must hold (default {THESIS_DEFAULTS.persist})"),
    )
    add_seed_arg(p, shown)
    p.add_argument(
        "--candidates",
        action=argparse.BooleanOptionalAction,
        default=DEFAULTS.candidates is not None,
        help=say(
            "announce each expected key as a candidate (candidate.<stream>) before it is committed, then confirm "
            "or retract it (default on; the committed keys are the same either way)"
        ),
    )
    p.add_argument(
        "--candidate-delay",
        type=NON_NEGATIVE,
        default=CANDIDATE_DEFAULTS.delay,
        metavar="S",
        help=say(
            f"seconds an expected key must stay expected before it is announced (default {CANDIDATE_DEFAULTS.delay:g})"
        ),
    )
