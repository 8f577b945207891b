"""``kfm listen [ENDPOINT]``: print a monitor's events as JSON lines: its keyframes, and its
candidates and their retractions unless ``--final-only``."""

from __future__ import annotations

import argparse
import json
import sys
import time

from stream.cli.common import NON_NEGATIVE, POSITIVE_INT, UsageError, endpoint_hint, zmq_endpoint
from stream.server import DEFAULT_EVENTS

__all__ = ["add_parser", "run"]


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
    p.add_argument("--count", type=POSITIVE_INT, metavar="N", help="exit after N events")
    p.add_argument("--timeout", type=NON_NEGATIVE, metavar="S", help="exit after S seconds")
    p.add_argument("--no-pose", action="store_true", help="leave the pose out of each line")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import zmq

    from stream.sinks.zeromq import EventSubscriber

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
    print(
        f"kfm listen: subscribed to {args.endpoint}, topic{'s' * (len(topics) > 1)} {shown}",
        file=sys.stderr,
        flush=True,
    )
    seen = 0
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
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
