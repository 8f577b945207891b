"""The ``kfm`` command line: ``info``, ``extract``, ``evaluate``, ``replay``, ``monitor``, ``listen``,
``compare``, ``demo``.

Bad input (a malformed file, an impossible ``-k``) prints one line,
``kfm: error: FILE:LINE: reason``, on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from replay import MocapFormatError, Motion, load_motion, write_bvh
from replay.formats.asfamc import AMC_DEFAULT_FPS
from replay.limits import MAX_FPS, MIN_FPS
from stream import __version__
from stream.live.events import KeyframeEvent
from stream.live.processor import ProcessorConfig
from stream.selection.clustering import FEATURES, extract_keyframes
from stream.server import ServerConfig

__all__ = ["main"]

#: The live processor's defaults, which the flags show and use (one place: ProcessorConfig).
DEFAULTS = ProcessorConfig()


class UsageError(Exception):
    """Bad input from the user: reported on one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (``kfm: error: argument -k: ...``) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"kfm: error: {message} (see {self.prog} --help)\n")


def _number_type(kind, low=None, high=None, low_open=False, what=""):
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


POSITIVE_INT = _number_type(int, 1, what="a whole number of at least 1")
POSITIVE = _number_type(float, 0.0, low_open=True, what="a positive number")
NON_NEGATIVE = _number_type(float, 0.0, what="0 or a positive number")
SEED = _number_type(int, 0, 2**32 - 1, what="a whole number from 0 to 4294967295")
PORT = _number_type(int, 0, 65535, what="a port from 0 (any free one) to 65535")
FPS = _number_type(float, MIN_FPS, MAX_FPS, what=f"a frame rate from {MIN_FPS:g} to {MAX_FPS:g} Hz")


def _add_motion_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a .bvh file or an .amc trial")
    p.add_argument("--asf", metavar="PATH", help="skeleton of an .amc trial (default: the one .asf in its folder)")
    p.add_argument(
        "--fps",
        type=FPS,
        metavar="HZ",
        help=f"frame rate; AMC files carry none (default {AMC_DEFAULT_FPS:g}); for a BVH it overrides the file's",
    )


def _load(args: argparse.Namespace) -> Motion:
    is_bvh = Path(args.file).suffix.lower() == ".bvh"
    if args.asf is not None and is_bvh:
        raise UsageError(f"--asf is for .amc trials; {args.file} is a BVH file, which holds its own skeleton")
    m = load_motion(args.file, asf=args.asf, fps=None if is_bvh else args.fps)
    if args.fps is not None and is_bvh:
        print(f"kfm: note: --fps {args.fps:g} overrides the file's {m.fps:g} fps", file=sys.stderr)
        m = dataclasses.replace(m, fps=args.fps)
    return m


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


def _extract(args: argparse.Namespace) -> int:
    m = _load(args)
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


def _replay(args: argparse.Namespace) -> int:
    from replay.replayer import OscSender, Replayer, ZmqSender, parse_host_port, terminal_progress

    m = _load(args)
    if args.osc:
        try:
            sender: OscSender | ZmqSender = OscSender(*parse_host_port(args.osc))
        except ValueError as e:
            raise UsageError(f"--osc: {e}") from None
        from replay import protocol

        try:  # the protocol knows what fits a datagram
            protocol.frame_osc(args.stream, 0, 0, m.fps, 0, m.positions[0])
        except ValueError as e:
            raise UsageError(f"{args.file}: {e}; use --zmq") from None
    else:
        import zmq

        try:
            sender = ZmqSender(args.zmq, block=args.speed == 0)
        except zmq.ZMQError as e:
            raise UsageError(f"--zmq {args.zmq}: {e}{_endpoint_hint(args.zmq)}") from None
    replayer = Replayer(m, sender, stream=args.stream, speed=args.speed, loop=args.loop, frames=args.frames)
    where = args.osc or args.zmq
    print(
        f"kfm replay: {args.file} as stream {args.stream!r} (instance {replayer.instance}) to {where}, "
        f"{m.n_frames} frames at {m.fps:g} fps x {args.speed:g}{', looping' if args.loop else ''}",
        file=sys.stderr,
    )
    if args.wait > 0 and not sender.wait_for_subscriber(args.wait):
        sender.close(linger=0)
        raise UsageError(
            f"no monitor subscribed at {args.zmq} within {args.wait:g} s; start `kfm monitor` first, "
            "or --wait 0 to send to whoever listens"
        )
    progress = terminal_progress if sys.stderr.isatty() else None
    interrupted = False
    try:
        stats = replayer.run(progress=progress)
    except KeyboardInterrupt:
        stats, interrupted = replayer.stats, True
    finally:
        sender.close(linger=2.0 if interrupted else None)
    if progress:
        sys.stderr.write("\n")
    print(
        f"kfm replay: sent {stats.frames} frames in {stats.elapsed:.3f} s ({stats.rate:,.0f} fr/s), "
        f"{stats.skeletons} skeleton messages, max lag {stats.max_lag * 1000:.2f} ms",
        file=sys.stderr,
    )
    return 0


def _endpoint_hint(endpoint: str) -> str:
    """A hint for a ZeroMQ endpoint without its transport."""
    return "" if "://" in endpoint else f" (a ZeroMQ endpoint names its transport: tcp://{endpoint})"


def _processor_config(args: argparse.Namespace):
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
    )


def _add_selector_args(p: argparse.ArgumentParser) -> None:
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


def _motion_files(paths: Sequence[str]) -> list[Path]:
    """Files named, and the .bvh / .amc files under folders named, in sorted order."""
    from replay.formats.load import MOTION_SUFFIXES

    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.suffix.lower() in MOTION_SUFFIXES and f.is_file())
            if not found:
                raise UsageError(f"{p}: no .bvh or .amc files in this folder")
            files += found
        else:
            files.append(p)  # a missing or unknown file is reported when it is read
    return files


class _Progress:
    """A bar over files on stderr (a line per file when stderr is not a terminal)."""

    def __init__(self, total: int) -> None:
        self.total, self.tty, self.t0 = total, sys.stderr.isatty(), time.perf_counter()

    def show(self, done: int, name: str, step: str = "") -> None:
        width = 24
        bar = "#" * (width * done // max(self.total, 1))
        line = f"[{bar:<{width}}] {done}/{self.total} {name} {step}"
        if self.tty:
            sys.stderr.write(f"\r{line[:100]:<100}")
        elif not step:
            sys.stderr.write(f"kfm evaluate: {line}\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.tty:
            sys.stderr.write("\n")
        sys.stderr.write(f"kfm evaluate: {self.total} files in {time.perf_counter() - self.t0:.1f} s\n")


def _evaluate(args: argparse.Namespace) -> int:
    from stream.evaluation.evaluate import METHODS, PLOT_RATIOS, evaluate_files
    from stream.evaluation.report import clip_table, plot_curves, summary_table
    from stream.evaluation.results import ClipFailure, ClipResult

    methods = [m for spec in args.methods for m in spec.split(",") if m] if args.methods else list(METHODS)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise UsageError(f"unknown method {unknown[0]!r}; expected some of {', '.join(METHODS)}")
    if "optimal" not in methods:
        methods.insert(0, "optimal")  # every ratio is to it
    if args.k is None and args.ratio is None:
        args.k = 5
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("--plot needs matplotlib: pip install 'kfm[plot]' (make eval installs it)") from None
    if args.max_latency >= ProcessorConfig.max_span:
        raise UsageError(f"--max-latency must be under {ProcessorConfig.max_span:g} s, not {args.max_latency:g}")
    stream_config = ProcessorConfig(max_latency=args.max_latency, key_error=args.key_error)
    files = _motion_files(args.paths)
    progress = _Progress(len(files))

    def on_clip(result: ClipResult | ClipFailure) -> None:
        if isinstance(result, ClipFailure):
            line = f"kfm: error: {result.error}"
            print(f"\n{line}" if progress.tty else line, file=sys.stderr)
        elif not args.quiet and args.json != "-":  # with --json -, stdout is the JSON alone
            print(clip_table(result.file, result), flush=True)

    run = evaluate_files(
        files,
        k=args.k,
        ratio=args.ratio,
        methods=methods,
        curve_ratios=PLOT_RATIOS if args.plot else (),
        stream_config=stream_config,
        on_method=progress.show,
        on_clip=on_clip,
    )
    progress.show(len(files), "")
    progress.close()
    if run.clips and args.json != "-":
        print(summary_table(run.summary, len(run.clips)))
    if run.failed:
        print(f"kfm evaluate: {len(run.failed)} of {len(files)} files failed", file=sys.stderr)
    if args.json:
        text = json.dumps(run.to_json(), indent=1)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    if args.plot and run.clips:
        plot_curves(run.clips, args.plot, title=f"{len(run.clips)} clips")
        print(f"kfm evaluate: wrote {args.plot}", file=sys.stderr)
    return 2 if run.failed or not run.clips else 0


def _monitor(args: argparse.Namespace) -> int:
    from replay.replayer import DEFAULT_ZMQ, parse_host_port
    from stream.live.monitor import Monitor
    from stream.server import serve

    events_osc = None
    if args.events_osc:
        try:
            events_osc = parse_host_port(args.events_osc)
        except ValueError as e:
            raise UsageError(f"--events-osc: {e}") from None
    zmq_in = args.zmq if args.zmq else (None if args.osc_port is not None else DEFAULT_ZMQ)
    cfg = ServerConfig(
        zmq=zmq_in,
        osc_port=args.osc_port,
        events=args.events or None,
        events_osc=events_osc,
        stats_every=args.stats_every,
        until_end=args.until_end,
        idle_exit=args.idle_exit,
    )
    config = _processor_config(args)
    rec, sink = _rerun(args)
    monitor = Monitor(config, warn=lambda line: print(f"kfm monitor: {line}", file=sys.stderr, flush=True), sink=sink)

    def ready(bound: dict) -> None:
        print(
            f"kfm monitor: listening on {', '.join(f'{k} {v}' for k, v in bound.items())}", file=sys.stderr, flush=True
        )

    def print_events(events: list[KeyframeEvent]) -> None:
        for e in events:
            print(json.dumps({k: v for k, v in e.to_json().items() if k != "pose"}), flush=True)

    import zmq

    interrupted = False
    try:
        serve(monitor, cfg, ready=ready, also=print_events if args.print_events else None)
    except KeyboardInterrupt:
        interrupted = True
    except (OSError, zmq.ZMQError) as e:
        hint = "".join(_endpoint_hint(x) for x in (cfg.zmq, cfg.events) if x)
        raise UsageError(f"cannot open sockets: {e}{hint}") from None
    finally:
        _close_rerun(rec, sink, timeout=0.5 if interrupted else None)
    return 0


def _rerun(args: argparse.Namespace):
    """The recording and sink for ``--rerun MODE [ARG]``; (None, None) for none."""
    mode, arg = _rerun_mode(args.rerun)
    if mode == "none":
        return None, None
    from stream.view.viewer import RerunSink

    rec, where = _open_viewer(mode, arg)
    return rec, (RerunSink(rec) if rec is not None else None)


def _open_viewer(mode: str, arg: str | None, required: bool = False, **kwargs):
    """``open_recording``; a viewer that cannot be started or reached is one line, and then the command goes
    on without it (exit 2 if ``required``). Returns (recording or None, where)."""
    from stream.view.viewer import ViewerUnavailable, open_recording

    try:
        rec, where = open_recording(mode, arg, **kwargs)
    except ValueError as e:
        raise UsageError(str(e)) from None
    except ViewerUnavailable as e:
        if required:
            raise UsageError(f"rerun: {e}") from None
        print(f"kfm: rerun: {e}; going on without the viewer", file=sys.stderr, flush=True)
        return None, ""
    if where:
        print(f"kfm: {where}", file=sys.stderr, flush=True)
    return rec, where


_ABANDONED: list = []  # set when a viewer did not take its recording: main() then exits without waiting for it


def _close_rerun(rec, sink, timeout: float | None = None) -> None:
    """Send what is buffered and close, within a bounded time whatever the viewer does."""
    from stream.view.viewer import CLOSE_TIMEOUT, close_recording

    if rec is None:
        return
    if sink is not None:
        sink.flush()
        sink.send_blueprint()
    timeout = CLOSE_TIMEOUT if timeout is None else timeout
    if not close_recording(rec, timeout):
        print(
            f"kfm: rerun: the viewer did not take the recording within {timeout:g} s; not waiting for it",
            file=sys.stderr,
            flush=True,
        )
        _ABANDONED.append(rec)


def _listen(args: argparse.Namespace) -> int:
    import zmq

    ctx: zmq.Context = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, args.topic.encode())
    try:
        sub.connect(args.endpoint)
    except zmq.ZMQError as e:
        raise UsageError(f"{args.endpoint}: {e}{_endpoint_hint(args.endpoint)}") from None
    print(f"kfm listen: subscribed to {args.endpoint}, topic {args.topic!r}", file=sys.stderr, flush=True)
    seen = 0
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    try:
        while args.count is None or seen < args.count:
            wait = 1000 if deadline is None else max(0, int((deadline - time.monotonic()) * 1000))
            if not sub.poll(wait):
                if deadline is not None and time.monotonic() >= deadline:
                    break
                continue
            parts = sub.recv_multipart()
            try:
                doc = json.loads(parts[1]) if len(parts) > 1 else None
            except ValueError:
                doc = None
            if not isinstance(doc, dict):
                print(f"kfm listen: skipped a message that is not JSON on topic {parts[0][:60]!r}", file=sys.stderr)
                continue
            if args.no_pose:
                doc.pop("pose", None)
            print(json.dumps(doc), flush=True)
            seen += 1
    except KeyboardInterrupt:
        pass
    finally:
        sub.close()
    return 0


def _compare(args: argparse.Namespace) -> int:
    from stream.view.compare import log_comparison
    from stream.view.viewer import open_hint

    m = _load(args)
    if not 1 <= args.k <= m.n_frames:
        raise UsageError(f"{args.file}: -k {args.k} must be between 1 and its {m.n_frames} frames")
    try:
        lri = extract_keyframes(m, k=args.k, features="lri", seed=args.seed)
        cart = extract_keyframes(m, k=args.k, features="cartesian", seed=args.seed)
    except ValueError as e:
        raise UsageError(f"{args.file}: {e}") from None
    # in the current folder: the motion's own folder may be read-only (a shared data set)
    mode, arg = _rerun_mode(args.rerun, default=("save", f"{Path(args.file).stem}_compare.rrd"))
    if mode == "none":
        raise UsageError("kfm compare needs a Rerun output (spawn, save PATH, serve or connect)")
    # its own application id: a viewer keeps one active blueprint per application
    rec, where = _open_viewer(mode, arg, required=True, application_id="kfm compare")
    log_comparison(rec, m, lri, cart, loops=args.loops)
    _close_rerun(rec, None)
    print(f"LRI keyframes:       {' '.join(map(str, lri.indices))} (PCA {lri.pca_dims} dims)")
    print(f"Cartesian keyframes: {' '.join(map(str, cart.indices))} (PCA {cart.pca_dims} dims)")
    if mode == "save":
        print(f"kfm compare: saved {arg}; {open_hint(str(arg))}", file=sys.stderr)
    return 0


def _rerun_mode(spec: list[str] | None, default=("none", None)) -> tuple[str, str | None]:
    if not spec:
        return default
    if len(spec) > 2:
        raise UsageError(f"--rerun takes a mode and at most one argument, not {' '.join(spec)}")
    return spec[0], (spec[1] if len(spec) > 1 else None)


def _demo(args: argparse.Namespace) -> int:
    import os
    import threading

    from replay.data import DEMO_CLIP
    from replay.replayer import Replayer, ZmqSender
    from stream.live.monitor import Monitor
    from stream.server import serve
    from stream.view.viewer import RerunSink, open_hint

    m = load_motion(DEMO_CLIP)
    display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    default = ("spawn", None) if display else ("save", args.save)
    mode, arg = _rerun_mode(args.rerun, default=default)
    config = _processor_config(args)
    rec, where = _open_viewer(mode, arg, blueprint_streams=["demo"])
    sink = RerunSink(rec) if rec is not None else None
    events: list[KeyframeEvent] = []
    monitor = Monitor(config, sink=sink)
    bound: dict = {}
    started, stop = threading.Event(), threading.Event()
    cfg = ServerConfig(zmq="tcp://127.0.0.1:0", events="tcp://127.0.0.1:0", until_end=True, stats_every=0)

    def ready(endpoints: dict) -> None:
        bound.update(endpoints)
        started.set()

    thread = threading.Thread(
        target=serve,
        args=(monitor, cfg, stop),
        daemon=True,
        kwargs=dict(ready=ready, also=events.extend, log=lambda line: None),
    )
    sender = None
    try:
        thread.start()
        if not started.wait(60):
            raise UsageError("the monitor did not start")
        sender = ZmqSender(bound["zmq"])
        print(
            f"kfm demo: {DEMO_CLIP.name} ({m.n_frames} frames at {m.fps:g} fps) -> monitor on {bound['zmq']} "
            f"at x{args.speed:g}",
            file=sys.stderr,
        )
        if not sender.wait_for_subscriber(10):
            raise UsageError("the monitor did not subscribe within 10 s")
        Replayer(m, sender, stream="demo", speed=args.speed).run()
        sender.close()
        sender = None
        deadline = time.monotonic() + 60  # for the monitor to see the end of the stream
        while thread.is_alive() and time.monotonic() < deadline:  # short steps: a signal is handled at once
            thread.join(0.1)
        stop.set()
        _close_rerun(rec, sink)
    except BaseException:  # Ctrl-C, SIGTERM or an error: end everything within a bounded time
        stop.set()
        if sender is not None:
            sender.close(linger=0)
        thread.join(1.0)
        _close_rerun(rec, None, timeout=0.2)
        raise
    print(f"{'seq':>6} {'time (s)':>9} {'cluster':>8} {'score':>7} {'segment':>11} {'latency':>8}")
    for e in events:
        score = "-" if e.score is None else f"{e.score:.3f}"
        print(
            f"{e.seq:>6} {e.time:>9.3f} {e.cluster:>8} {score:>7} "
            f"{e.segment_start:>5}-{e.segment_end:<5} {e.latency_frames:>5} fr"
        )
    print(f"kfm demo: {len(events)} keyframes; {monitor.summary()}", file=sys.stderr)
    if mode == "save" and rec is not None:
        print(f"kfm demo: saved {arg}; {open_hint(str(arg))}", file=sys.stderr)
    elif where:
        print(f"kfm: {where}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="kfm",
        description="Keyframes of skeletal motion: LRI coordinates, PCA and K-means (the thesis method).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "info",
        help="joints, frames, fps, units, body height, duration of a motion file",
        description="Print what a motion file holds.",
    )
    _add_motion_args(p)
    p.set_defaults(run=_info)

    p = sub.add_parser(
        "extract",
        help="the thesis' keyframes of a motion file",
        description="Pick k keyframes: features, standardise, PCA to 95% of the variance, "
        "K-means, and in each cluster the frame where the motion turns most.",
    )
    _add_motion_args(p)
    p.add_argument("-k", type=POSITIVE_INT, default=5, help="number of keyframes (clusters), default 5")
    p.add_argument("--features", choices=FEATURES, default="lri", help="pose features, default lri")
    p.add_argument("--seed", type=SEED, default=0, help="K-means seed, default 0")
    p.add_argument("--json", metavar="OUT", help="write the keyframes as JSON ('-' for stdout)")
    p.add_argument("--poses-bvh", metavar="OUT", help="write the key poses as a BVH, one frame per keyframe")
    p.set_defaults(run=_extract)

    from stream.evaluation.evaluate import METHODS

    p = sub.add_parser(
        "evaluate",
        help="keyframe quality of every selector against the exact optimum",
        description="Measure each method's keyframes on motion files: reconstruction error "
        "(linear interpolation between keys), coverage, and the ratio to the exact optimum "
        "with as many keys. The stream methods run the live processor and pick their own count.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="motion files or folders (searched for .bvh and .amc)")
    count = p.add_mutually_exclusive_group()
    count.add_argument("-k", type=POSITIVE_INT, help="keyframes per clip (default 5)")
    count.add_argument(
        "--ratio",
        type=_number_type(float, 0.0, 1.0, low_open=True, what="a fraction in (0, 1]"),
        metavar="R",
        help="keyframes as a fraction of each clip's frames (instead of -k), e.g. 0.05",
    )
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
    p.add_argument(
        "--max-latency",
        type=POSITIVE,
        default=DEFAULTS.max_latency,
        metavar="S",
        help=f"the stream methods' --max-latency (default {DEFAULTS.max_latency:g})",
    )
    p.add_argument(
        "--key-error",
        type=POSITIVE,
        default=DEFAULTS.key_error,
        metavar="F",
        help=f"the stream method's --key-error (default {DEFAULTS.key_error:g})",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="only the summary, not a table per clip")
    p.set_defaults(run=_evaluate)

    from replay.replayer import DEFAULT_ZMQ
    from stream.server import DEFAULT_EVENTS

    p = sub.add_parser(
        "replay",
        help="stream a motion file over ZeroMQ or OSC as if it came from a stage",
        description="Send a motion file frame by frame, paced at its frame rate times --speed. "
        "Frame n leaves at t0 + n / (fps x speed).",
    )
    _add_motion_args(p)
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--zmq",
        metavar="ENDPOINT",
        default=DEFAULT_ZMQ,
        help=f"connect to a monitor at this ZeroMQ endpoint (default {DEFAULT_ZMQ})",
    )
    where.add_argument("--osc", metavar="HOST:PORT", help="send OSC over UDP instead")
    p.add_argument(
        "--speed", type=NON_NEGATIVE, default=1.0, help="time scale; 0 sends as fast as possible (default 1)"
    )
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument("--frames", type=POSITIVE_INT, metavar="N", help="stop after N frames")
    p.add_argument("--stream", default="mocap", help="stream name (default mocap)")
    p.add_argument(
        "--wait",
        type=NON_NEGATIVE,
        default=5.0,
        metavar="S",
        help="seconds to wait for a ZeroMQ subscriber (a monitor) before sending; none by then is an "
        "error (default 5, room for a monitor started at the same moment; 0: send at once, to whoever listens)",
    )
    p.set_defaults(run=_replay)

    p = sub.add_parser(
        "monitor",
        help="pick keyframes of live streams and publish them as events",
        description="Receive mocap streams, run one live keyframe processor per stream, publish "
        "keyframe events. Counts print every --stats-every seconds and at exit.",
    )
    p.add_argument(
        "--zmq",
        metavar="ENDPOINT",
        help=f"bind this ZeroMQ endpoint for mocap input (default {DEFAULT_ZMQ} unless --osc-port)",
    )
    p.add_argument("--osc-port", type=PORT, metavar="PORT", help="also (or only) take OSC input on this UDP port")
    p.add_argument(
        "--events",
        metavar="ENDPOINT",
        default=DEFAULT_EVENTS,
        help=f"bind this ZeroMQ endpoint for keyframe events (default {DEFAULT_EVENTS}; '' for none)",
    )
    p.add_argument("--events-osc", metavar="HOST:PORT", help="also send /keyframe OSC messages there")
    p.add_argument("-k", type=POSITIVE_INT, default=DEFAULTS.k, help=f"clusters per stream (default {DEFAULTS.k})")
    p.add_argument(
        "--refit",
        type=POSITIVE,
        default=DEFAULTS.refit,
        metavar="S",
        help=f"seconds of stream between model updates (default {DEFAULTS.refit:g})",
    )
    p.add_argument(
        "--max-latency",
        type=POSITIVE,
        default=DEFAULTS.max_latency,
        metavar="S",
        help=f"longest wait for an event (default {DEFAULTS.max_latency:g})",
    )
    p.add_argument(
        "--persist",
        type=POSITIVE_INT,
        default=DEFAULTS.persist,
        metavar="N",
        help=f"frames a cluster change must hold (default {DEFAULTS.persist})",
    )
    p.add_argument("--seed", type=SEED, default=DEFAULTS.seed, help=f"MiniBatchKMeans seed (default {DEFAULTS.seed})")
    p.add_argument(
        "--stats-every",
        type=NON_NEGATIVE,
        default=ServerConfig.stats_every,
        metavar="S",
        help=f"seconds between count lines (0: at exit; default {ServerConfig.stats_every:g})",
    )
    p.add_argument("--print-events", action="store_true", help="also print events (without poses) as JSON lines")
    p.add_argument("--until-end", action="store_true", help="exit when every stream seen has ended")
    p.add_argument(
        "--idle-exit",
        type=POSITIVE,
        metavar="S",
        help="exit after S seconds without input (counted from the start until input comes)",
    )
    _add_selector_args(p)
    p.add_argument(
        "--rerun",
        nargs="+",
        metavar="MODE",
        help="show it in Rerun: spawn [PORT] | save PATH | serve [PORT] | connect [URL] | none (the default)",
    )
    p.set_defaults(run=_monitor)

    rerun_help = "spawn [PORT] | save PATH | serve [PORT] | connect [URL] | none"
    p = sub.add_parser(
        "compare",
        help="a Rerun recording: the motion between its LRI and Cartesian keyframes",
        description="Extract LRI and Cartesian keyframes and show them flanking the original motion, "
        "looping, as in the thesis' survey (LRI left, Cartesian right).",
    )
    _add_motion_args(p)
    p.add_argument("-k", type=POSITIVE_INT, default=5, help="keyframes per set, default 5")
    p.add_argument("--seed", type=SEED, default=0, help="K-means seed, default 0")
    p.add_argument("--loops", type=POSITIVE_INT, default=2, help="passes over the motion, default 2")
    p.add_argument("--rerun", nargs="+", metavar="MODE", help=f"{rerun_help} (default: save FILE_compare.rrd)")
    p.set_defaults(run=_compare)

    p = sub.add_parser(
        "demo",
        help="the embedded clip through the live monitor into Rerun",
        description="Replay the embedded CMU walk over a loopback ZeroMQ socket into the live "
        "monitor, show it in Rerun (a viewer when there is a display, else demo.rrd) and print "
        "the keyframes found.",
    )
    p.add_argument("--speed", type=NON_NEGATIVE, default=2.0, help="replay speed, default 2")
    p.add_argument("--save", default="demo.rrd", metavar="PATH", help="where to save without a display")
    p.add_argument(
        "--rerun", nargs="+", metavar="MODE", help=f"{rerun_help} (default: spawn with a display, else save)"
    )
    p.add_argument("-k", type=POSITIVE_INT, default=DEFAULTS.k, help=f"clusters, default {DEFAULTS.k}")
    p.add_argument("--refit", type=POSITIVE, default=DEFAULTS.refit, metavar="S", help=argparse.SUPPRESS)
    p.add_argument("--max-latency", type=POSITIVE, default=DEFAULTS.max_latency, metavar="S", help=argparse.SUPPRESS)
    p.add_argument("--persist", type=POSITIVE_INT, default=DEFAULTS.persist, metavar="N", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=SEED, default=DEFAULTS.seed, help=argparse.SUPPRESS)
    _add_selector_args(p)
    p.set_defaults(run=_demo)

    p = sub.add_parser(
        "listen",
        help="print keyframe events as JSON lines",
        description="Subscribe to a monitor's events and print each as one JSON line.",
    )
    p.add_argument("endpoint", nargs="?", default=DEFAULT_EVENTS, help=f"default {DEFAULT_EVENTS}")
    p.add_argument(
        "--topic", default="keyframe.", help="topic prefix (default 'keyframe.'; 'keyframe.walk' for one stream)"
    )
    p.add_argument("--count", type=POSITIVE_INT, metavar="N", help="exit after N events")
    p.add_argument("--timeout", type=NON_NEGATIVE, metavar="S", help="exit after S seconds")
    p.add_argument("--no-pose", action="store_true", help="leave the pose out of each line")
    p.set_defaults(run=_listen)
    return parser


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Ctrl-C and SIGTERM end every command cleanly, even when started from a script that ignores SIGINT
    # for its background jobs (Python keeps an inherited "ignore")
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    status = _run(args)
    if _ABANDONED:  # a viewer holds the recording's gRPC client: exit without waiting for it
        from stream.view.viewer import stop_served

        stop_served()  # os._exit skips the atexit handlers that would
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _run(args: argparse.Namespace) -> int:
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
