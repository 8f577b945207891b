"""The NATS JetStream flags that ``kfm replay``, ``kfm monitor`` and ``kfm listen`` share, and the
replay of one file as many streams (docs/scale.md)."""

from __future__ import annotations

import argparse
import sys
import threading

from replay.playback.nats import DEFAULT_NATS, DEFAULT_PARTITIONS, MAX_AGE, MAX_BYTES, Retention
from stream.cli.common import POSITIVE, POSITIVE_INT, UsageError

__all__ = ["add_nats_args", "add_nats_flag", "nats_url", "replay_over_nats", "retention", "needs_nats"]

NATS_HELP = f"NATS JetStream at this URL (nats://HOST:PORT; {DEFAULT_NATS} if no value)"


def nats_url(text: str) -> str:
    """``nats://HOST:PORT``, ``HOST:PORT`` or ``PORT`` -> a NATS URL (argparse type)."""
    from replay.wire.endpoints import parse_host_port

    rest = text[len("nats://") :] if text.startswith("nats://") else text
    try:
        host, port = parse_host_port(rest)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return f"nats://{host}:{port}"


def add_nats_flag(where, help: str) -> None:
    """``--nats [URL]`` on a parser or a group of mutually exclusive flags, saying ``help``."""
    where.add_argument("--nats", type=nats_url, nargs="?", const=DEFAULT_NATS, metavar="URL", help=help)


def add_nats_args(p: argparse.ArgumentParser, lease: bool = False) -> None:
    """The frames stream's flags (its partitions and what it keeps, for whoever makes it first),
    and with ``lease`` the monitors' lease."""
    p.add_argument(
        "--partitions",
        type=POSITIVE_INT,
        metavar="N",
        help=f"with --nats: partitions of the stream names when the frames stream is made (default "
        f"{DEFAULT_PARTITIONS}: room for as many monitors); fixed from then on",
    )
    p.add_argument(
        "--nats-retain",
        type=POSITIVE,
        metavar="S",
        help=f"with --nats: keep S seconds of frames in JetStream (default {MAX_AGE:g} when the stream "
        "is made; given, it sets the stream's limit); a take longer than that cannot be rebuilt whole by a monitor "
        "that takes it over",
    )
    p.add_argument(
        "--nats-retain-bytes",
        type=POSITIVE_INT,
        metavar="N",
        help=f"with --nats: keep at most N bytes of frames (default {MAX_BYTES} when the stream is made; "
        "given, it sets the stream's limit); the oldest go first",
    )
    if lease:
        p.add_argument(
            "--lease",
            type=POSITIVE,
            default=3.0,
            metavar="S",
            help="with --nats: seconds a monitor that stops answering keeps its partitions before the others take "
            "them over (default 3; set by the first monitor)",
        )


def needs_nats() -> None:
    try:
        import nats  # noqa: F401
    except ImportError:
        raise UsageError("--nats needs nats-py: pip install 'keyframe-mocap[nats]'") from None


def retention(args: argparse.Namespace) -> Retention | None:
    """The limits the flags set (None: leave the stream's as they are; a limit not given stays as it is)."""
    if args.nats_retain is None and args.nats_retain_bytes is None:
        return None
    return Retention(max_age=args.nats_retain, max_bytes=args.nats_retain_bytes)


def replay_over_nats(args: argparse.Namespace, motion) -> int:
    """``kfm replay FILE --nats URL [--streams N]``: the file as one stream, or as N streams named
    ``<stream>-00`` .. side by side (each its own instance), every message stored by JetStream."""
    from replay.playback import Replayer
    from replay.playback.nats import NatsSender
    from replay.wire.nats import check_stream_name

    needs_nats()
    names = [args.stream] if args.streams is None else [f"{args.stream}-{i:02d}" for i in range(args.streams)]
    try:
        for name in names:
            check_stream_name(name)
    except ValueError as e:
        raise UsageError(f"--stream: {e}") from None
    try:
        sender = NatsSender(args.nats, args.partitions, retention(args))
    except (ConnectionError, ValueError) as e:
        raise UsageError(f"--nats {args.nats}: {e}") from None
    replayers = [
        Replayer(
            motion,
            sender,
            stream=name,
            speed=args.speed,
            loop=args.loop,
            frames=args.frames,
            batch=args.batch,
            rotations=not args.no_rotations,
        )
        for name in names
    ]
    print(
        f"kfm replay: {args.file} as {len(names)} stream{'s' * (len(names) > 1)} ({names[0]}"
        f"{' .. ' + names[-1] if len(names) > 1 else ''}) to {args.nats} ({sender.partitions} partitions), "
        f"{motion.n_frames} frames at {motion.fps:g} fps x {args.speed:g}{', looping' if args.loop else ''}",
        file=sys.stderr,
        flush=True,
    )
    stop = threading.Event()
    threads = [threading.Thread(target=r.run, args=(stop,), daemon=True) for r in replayers]
    for t in threads:
        t.start()
    interrupted = False
    try:
        for t in threads:
            while t.is_alive():
                t.join(0.2)
    except KeyboardInterrupt:
        stop.set()
        interrupted = True
        for t in threads:
            t.join(5.0)
    finally:
        sender.close(linger=5.0 if interrupted else None)
    frames = sum(r.stats.frames for r in replayers)
    elapsed = max(r.stats.elapsed for r in replayers)
    print(
        f"kfm replay: sent {frames} frames in {elapsed:.3f} s ({frames / max(elapsed, 1e-9):,.0f} fr/s), "
        f"{sender.sent} messages stored, {sender.retries} sent again, "
        f"max lag {max(r.stats.max_lag for r in replayers) * 1000:.2f} ms",
        file=sys.stderr,
    )
    return 0
