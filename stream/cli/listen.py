"""``kfm listen [ENDPOINT]``: print a monitor's events as JSON lines: its keyframes, and its
candidates and their retractions unless ``--final-only``."""

from __future__ import annotations

import argparse
import sys
import time

from replay.wire.endpoints import DEFAULT_EVENTS
from stream.cli.common import NON_NEGATIVE, POSITIVE_INT, UsageError, endpoint_hint, event_line, zmq_endpoint
from stream.cli.nats import NATS_HELP, add_nats_flag
from stream.live.events import event_from_json

__all__ = ["TIMED_OUT", "add_parser", "run"]

#: The exit status when --timeout ends the wait before --count events came (2 is a usage error).
TIMED_OUT = 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "listen",
        help="print keyframe events as JSON lines",
        description="Subscribe to a monitor's events and print each as one JSON line: committed keyframes "
        "(topic keyframe.<stream>; a keyframe that confirms a candidate names it in 'candidate') and "
        'candidates and retractions (topic candidate.<stream>; their JSON starts with "type").',
    )
    p.add_argument(
        "endpoint",
        nargs="?",
        type=zmq_endpoint,
        metavar="HOST:PORT",
        help=f"the monitor's events (default {DEFAULT_EVENTS.split('//')[1]}: kfm monitor's; a ZeroMQ URL too)",
    )
    p.add_argument("--events", type=zmq_endpoint, metavar="HOST:PORT", help="the same, as kfm monitor spells it")
    p.add_argument(
        "--topic",
        action="append",
        metavar="PREFIX",
        help="topic prefix, may be given more than once (default 'keyframe.' and 'candidate.'; "
        "'keyframe.walk' for one stream's keyframes)",
    )
    p.add_argument(
        "--final-only", action="store_true", help="only committed keyframes (topic keyframe.), no candidates"
    )
    add_nats_flag(
        p,
        f"read the events the monitors keep on {NATS_HELP}: every one kept, then the new ones (docs/scale.md)",
    )
    p.add_argument("--new", action="store_true", help="with --nats: only the events published from now on")
    p.add_argument("--count", type=POSITIVE_INT, metavar="N", help="exit after N events")
    p.add_argument(
        "--timeout",
        type=NON_NEGATIVE,
        metavar="S",
        help="exit after S seconds; with --count, fewer than N events by then is exit status 1",
    )
    p.add_argument(
        "--pose",
        action="store_true",
        help="print each event's pose too: its (J, 3) joint positions and, when the stream carries them, "
        "its (J, 4) local rotations (pose, pose_rotations)",
    )
    p.add_argument("--no-pose", action="store_true", help=argparse.SUPPRESS)  # the earlier default: now the default
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import zmq

    from stream.sinks.zeromq import EventSubscriber

    if args.new and not args.nats:
        raise UsageError("--new is for --nats")
    if args.nats:
        if args.endpoint or args.events or args.topic:
            raise UsageError("--nats reads the events from NATS: leave out the ZeroMQ endpoint and --topic")
        return _listen(args, _nats_reader(args), f"{args.nats}, {'new' if args.new else 'every kept'} event")
    if args.endpoint and args.events and args.endpoint != args.events:
        raise UsageError(f"two endpoints: {args.endpoint} and --events {args.events}; give one")
    args.endpoint = args.endpoint or args.events or DEFAULT_EVENTS
    topics = args.topic or ["keyframe.", "candidate."]
    if args.final_only:
        topics = [t for t in topics if t.startswith("keyframe.")] or ["keyframe."]
    try:
        sub = EventSubscriber(args.endpoint, topics)
    except zmq.ZMQError as e:
        raise UsageError(f"{args.endpoint}: {e}{endpoint_hint(args.endpoint)}") from None
    shown = ", ".join(repr(t) for t in topics)
    return _listen(args, sub, f"{args.endpoint}, topic{'s' * (len(topics) > 1)} {shown}", _nobody_hint(args.endpoint))


def _nats_reader(args: argparse.Namespace):
    from stream.cli.nats import needs_nats

    needs_nats()
    from stream.cluster import EventReader

    try:
        return EventReader(args.nats, args.final_only, args.new)
    except ConnectionError as e:
        raise UsageError(f"--nats: {e}") from None


def _listen(args: argparse.Namespace, sub, where: str, hint: str = "") -> int:
    """Print what ``sub`` receives (``receive(timeout)`` -> (topic, doc) or None) until --count or --timeout."""
    how_long = "" if args.timeout is None else f" for up to {args.timeout:g} s"
    print(
        f"kfm listen: subscribed to {where}; waiting for events{how_long}{hint}",
        file=sys.stderr,
        flush=True,
    )
    seen = skipped = 0
    interrupted = False
    kinds: dict[str, int] = {}
    t0 = time.monotonic()
    deadline = None if args.timeout is None else t0 + args.timeout
    try:
        while args.count is None or seen < args.count:
            wait = 1.0 if deadline is None else max(0.0, deadline - time.monotonic())
            got = sub.receive(wait)
            if got is None:
                if deadline is not None and time.monotonic() >= deadline:
                    break
                continue
            topic, doc = got
            if doc is None:
                print(f"kfm listen: skipped a message that is not JSON on topic {topic[:60]!r}", file=sys.stderr)
                skipped += 1
                continue
            try:
                kind = event_from_json(doc).kind
            except ValueError as e:
                print(
                    f"kfm listen: skipped a message on topic {topic[:60]!r} that is not a live event: {e}",
                    file=sys.stderr,
                )
                skipped += 1
                continue
            print(event_line(doc, args.pose), flush=True)
            seen += 1
            kinds[kind] = kinds.get(kind, 0) + 1
    except KeyboardInterrupt:
        interrupted = True
    finally:
        sub.close()
    parts = ", ".join(f"{n} {k}{'s' * (n != 1)}" for k, n in kinds.items())
    short = args.count is not None and seen < args.count and not interrupted
    said = (
        f"kfm listen: {seen} event{'s' * (seen != 1)}{f' ({parts})' if parts else ''} in {time.monotonic() - t0:.1f} s"
    )
    if skipped:
        said += f"; {skipped} message{'s' * (skipped != 1)} skipped"
    if short:  # a script waiting for N events tells a timeout from success by the status
        said += f"; timed out before --count {args.count} (exit {TIMED_OUT})"
    print(said, file=sys.stderr)
    return TIMED_OUT if short else 0


def _nobody_hint(endpoint: str) -> str:
    """`` (nothing listens there yet: ...)`` when a TCP endpoint refuses a connection right now."""
    import socket

    if not endpoint.startswith("tcp://"):
        return ""
    host, _, port = endpoint[len("tcp://") :].rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.5):
            return ""
    except (OSError, ValueError):
        return " (nothing listens there yet: start kfm monitor, or give its --events address; this waits for it)"
