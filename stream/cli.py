"""The ``kfm`` command line: ``info``, ``extract``, ``replay``, ``monitor``, ``listen``.

Bad input (a malformed file, an impossible ``-k``) prints one line,
``kfm: error: FILE:LINE: reason``, on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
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


def _replay(args: argparse.Namespace) -> int:
    from replay.replayer import OscSender, Replayer, ZmqSender, parse_host_port, terminal_progress

    if args.speed < 0:
        raise UsageError(f"--speed must be 0 (unpaced) or positive, not {args.speed:g}")
    m = _load(args)
    if args.osc:
        try:
            sender = OscSender(*parse_host_port(args.osc))
        except ValueError as e:
            raise UsageError(f"--osc: {e}") from None
        if m.skeleton.n_joints > 118:
            raise UsageError(f"{args.file}: {m.skeleton.n_joints} joints do not fit a safe OSC datagram; use --zmq")
    else:
        import zmq

        try:
            sender = ZmqSender(args.zmq, block=args.speed == 0)
        except zmq.ZMQError as e:
            raise UsageError(f"--zmq {args.zmq}: {e}") from None
    replayer = Replayer(m, sender, stream=args.stream, speed=args.speed, loop=args.loop, frames=args.frames)
    where = args.osc or args.zmq
    print(f"kfm replay: {args.file} as stream {args.stream!r} (instance {replayer.instance}) to {where}, "
          f"{m.n_frames} frames at {m.fps:g} fps x {args.speed:g}{', looping' if args.loop else ''}", file=sys.stderr)
    if not sender.wait_for_subscriber(args.wait):
        print(f"kfm replay: no subscriber after {args.wait:g} s, sending anyway", file=sys.stderr)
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
    print(f"kfm replay: sent {stats.frames} frames in {stats.elapsed:.3f} s ({stats.rate:,.0f} fr/s), "
          f"{stats.skeletons} skeleton messages, max lag {stats.max_lag * 1000:.2f} ms", file=sys.stderr)
    return 0


def _processor_config(args: argparse.Namespace):
    from .processor import ProcessorConfig

    try:
        return ProcessorConfig(k=args.k, refit=args.refit, max_latency=args.max_latency, persist=args.persist,
                               seed=args.seed)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _monitor(args: argparse.Namespace) -> int:
    from replay.replayer import DEFAULT_ZMQ, parse_host_port

    from .monitor import Monitor
    from .server import ServerConfig, serve

    events_osc = None
    if args.events_osc:
        try:
            events_osc = parse_host_port(args.events_osc)
        except ValueError as e:
            raise UsageError(f"--events-osc: {e}") from None
    zmq_in = args.zmq if args.zmq else (None if args.osc_port is not None else DEFAULT_ZMQ)
    cfg = ServerConfig(zmq=zmq_in, osc_port=args.osc_port, events=args.events or None, events_osc=events_osc,
                       stats_every=args.stats_every, until_end=args.until_end, idle_exit=args.idle_exit)
    monitor = Monitor(_processor_config(args),
                      warn=lambda line: print(f"kfm monitor: {line}", file=sys.stderr, flush=True))

    def ready(bound: dict) -> None:
        print(f"kfm monitor: listening on {', '.join(f'{k} {v}' for k, v in bound.items())}", file=sys.stderr,
              flush=True)

    def print_events(events: list[dict]) -> None:
        for e in events:
            print(json.dumps({k: v for k, v in e.items() if k != "pose"}), flush=True)

    import zmq

    try:
        serve(monitor, cfg, ready=ready, also=print_events if args.print_events else None)
    except KeyboardInterrupt:
        pass
    except (OSError, zmq.ZMQError) as e:
        raise UsageError(f"cannot open sockets: {e}") from None
    return 0


def _listen(args: argparse.Namespace) -> int:
    import zmq

    ctx = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, args.topic.encode())
    try:
        sub.connect(args.endpoint)
    except zmq.ZMQError as e:
        raise UsageError(f"{args.endpoint}: {e}") from None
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

    from replay.replayer import DEFAULT_ZMQ

    from .server import DEFAULT_EVENTS

    p = sub.add_parser("replay", help="stream a motion file over ZeroMQ or OSC as if it came from a stage",
                       description="Send a motion file frame by frame, paced at its frame rate times --speed. "
                       "Frame n leaves at t0 + n / (fps x speed).")
    _add_motion_args(p)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--zmq", metavar="ENDPOINT", default=DEFAULT_ZMQ,
                       help=f"connect to a monitor at this ZeroMQ endpoint (default {DEFAULT_ZMQ})")
    where.add_argument("--osc", metavar="HOST:PORT", help="send OSC over UDP instead")
    p.add_argument("--speed", type=float, default=1.0, help="time scale; 0 sends as fast as possible (default 1)")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--stream", default="mocap", help="stream name (default mocap)")
    p.add_argument("--wait", type=float, default=2.0, metavar="S",
                   help="seconds to wait for a ZeroMQ subscriber before sending (default 2)")
    p.set_defaults(run=_replay)

    p = sub.add_parser("monitor", help="pick keyframes of live streams and publish them as events",
                       description="Receive mocap streams, run one live keyframe processor per stream, publish "
                       "keyframe events. Counts print every --stats-every seconds and at exit.")
    p.add_argument("--zmq", metavar="ENDPOINT",
                   help=f"bind this ZeroMQ endpoint for mocap input (default {DEFAULT_ZMQ} unless --osc-port)")
    p.add_argument("--osc-port", type=int, metavar="PORT", help="also (or only) take OSC input on this UDP port")
    p.add_argument("--events", metavar="ENDPOINT", default=DEFAULT_EVENTS,
                   help=f"bind this ZeroMQ endpoint for keyframe events (default {DEFAULT_EVENTS}; '' for none)")
    p.add_argument("--events-osc", metavar="HOST:PORT", help="also send /keyframe OSC messages there")
    p.add_argument("-k", type=int, default=8, help="clusters per stream (default 8)")
    p.add_argument("--refit", type=float, default=2.0, metavar="S", help="seconds of stream between model updates")
    p.add_argument("--max-latency", type=float, default=1.0, metavar="S", help="longest wait for an event (default 1)")
    p.add_argument("--persist", type=int, default=3, metavar="N", help="frames a cluster change must hold (default 3)")
    p.add_argument("--seed", type=int, default=0, help="MiniBatchKMeans seed")
    p.add_argument("--stats-every", type=float, default=5.0, metavar="S", help="seconds between count lines (0: at exit)")
    p.add_argument("--print-events", action="store_true", help="also print events (without poses) as JSON lines")
    p.add_argument("--until-end", action="store_true", help="exit when every stream seen has ended")
    p.add_argument("--idle-exit", type=float, metavar="S", help="exit after S seconds without input")
    p.set_defaults(run=_monitor)

    p = sub.add_parser("listen", help="print keyframe events as JSON lines",
                       description="Subscribe to a monitor's events and print each as one JSON line.")
    p.add_argument("endpoint", nargs="?", default=DEFAULT_EVENTS, help=f"default {DEFAULT_EVENTS}")
    p.add_argument("--topic", default="keyframe.", help="topic prefix (default 'keyframe.'; 'keyframe.walk' for one stream)")
    p.add_argument("--count", type=int, metavar="N", help="exit after N events")
    p.add_argument("--timeout", type=float, metavar="S", help="exit after S seconds")
    p.add_argument("--no-pose", action="store_true", help="leave the pose out of each line")
    p.set_defaults(run=_listen)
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
