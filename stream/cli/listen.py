"""``kfm listen [ENDPOINT]``: print a monitor's keyframe events as JSON lines."""

from __future__ import annotations

import argparse
import json
import sys
import time

from stream.cli.common import NON_NEGATIVE, POSITIVE_INT, UsageError, endpoint_hint
from stream.server import DEFAULT_EVENTS

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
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
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import zmq

    from stream.sinks.zeromq import EventSubscriber

    try:
        sub = EventSubscriber(args.endpoint, args.topic)
    except zmq.ZMQError as e:
        raise UsageError(f"{args.endpoint}: {e}{endpoint_hint(args.endpoint)}") from None
    print(f"kfm listen: subscribed to {args.endpoint}, topic {args.topic!r}", file=sys.stderr, flush=True)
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
