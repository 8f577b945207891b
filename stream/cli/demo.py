"""``kfm demo``: the embedded clip through the live monitor into Rerun."""

from __future__ import annotations

import argparse
import sys
import threading

from replay import load_motion
from stream.cli.common import (
    NON_NEGATIVE,
    SPEED_HELP,
    UsageError,
    add_processor_args,
    add_selector_args,
    processor_config,
)
from stream.cli.viewing import RERUN_HELP, rerun_mode
from stream.live.events import KeyframeEvent, LiveEvent
from stream.live.selector import LatencyError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the embedded clip through the live monitor into Rerun",
        description="Replay the embedded CMU walk over a loopback ZeroMQ socket into the live "
        "monitor, show it in Rerun (a viewer when there is a display, else demo.rrd) and print "
        "the keyframes found.",
    )
    p.add_argument(
        "--speed",
        type=NON_NEGATIVE,
        default=2.0,
        help=SPEED_HELP + " (default 2)",
    )
    p.add_argument("--save", default="demo.rrd", metavar="PATH", help="where to save without a display")
    p.add_argument(
        "--rerun", nargs="+", metavar="MODE", help=f"{RERUN_HELP} (default: spawn with a display, else save)"
    )
    add_processor_args(p)
    add_selector_args(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import os

    from replay.data import DEMO_CLIP
    from replay.playback import Replayer, ZmqSender
    from stream.loop import LoopConfig, ServingThread
    from stream.sinks import ZmqEventsConfig
    from stream.sources import ZmqConfig
    from stream.view.adapter import RerunConfig
    from stream.view.viewer import RerunArgumentError, open_hint

    m = load_motion(DEMO_CLIP)
    display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    default = ("spawn", None) if display else ("save", args.save)
    mode, arg = rerun_mode(args.rerun, default=default)
    config = processor_config(args)
    try:  # a bound the clip's rate cannot keep: refused now, not after a replay the monitor refuses
        config.frames(m.fps)
    except LatencyError as refused:
        raise UsageError(f"{DEMO_CLIP.name}: {refused}") from None
    try:  # the view, logging off the processing path; closed within a bound at the end
        sink = RerunConfig(mode, arg, config, streams=("demo",)).open(None, _say)
    except RerunArgumentError as bad:
        raise UsageError(str(bad)) from None
    rec, where = sink.recording, sink.where
    events: list[LiveEvent] = []
    served = ServingThread(
        config,
        [ZmqConfig("tcp://127.0.0.1:0")],
        [ZmqEventsConfig("tcp://127.0.0.1:0")],
        LoopConfig(until_end=True, stats_every=0),
        view=sink,
        also=events.extend,
    )
    sender = None
    try:
        try:
            bound = served.start(60)
        except TimeoutError as timeout:
            raise UsageError(str(timeout)) from None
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
        served.join(60)  # for the monitor to see the end of the stream
        served.stop()
        sink.close()
    except BaseException:  # Ctrl-C, SIGTERM or an error: end everything within a bounded time
        if sender is not None:
            sender.close(linger=0)
        served.stop(1.0)
        sink.close_timeout = sink.drain_timeout = 0.2
        sink.close()
        raise
    keys = [e for e in events if isinstance(e, KeyframeEvent)]
    print(f"{'seq':>6} {'time (s)':>9} {'cluster':>8} {'score':>7} {'segment':>11} {'latency':>8}")
    for e in keys:
        score = "-" if e.score is None else f"{e.score:.3f}"
        print(
            f"{e.seq:>6} {e.time:>9.3f} {e.cluster:>8} {score:>7} "
            f"{e.segment_start:>5}-{e.segment_end:<5} {e.latency_frames:>5} fr"
        )
    print(f"kfm demo: {len(keys)} keyframes; {served.monitor.summary()}", file=sys.stderr)
    if mode == "save" and rec is not None:
        print(f"kfm demo: saved {arg}; {open_hint(str(arg))}", file=sys.stderr)
    elif where:
        print(f"kfm: {where}", file=sys.stderr)
    if mode == "serve" and rec is not None:  # the frames are done; the browser may still be on its way
        try:  # said inside: a Ctrl-C that comes as soon as it is said still ends the demo cleanly
            print("kfm demo: the recording is served until Ctrl-C", file=sys.stderr, flush=True)
            threading.Event().wait()
        except KeyboardInterrupt:  # (SIGTERM too): the server ends with us
            pass
    return 0


def _say(line: str) -> None:
    print(f"kfm: {line}", file=sys.stderr, flush=True)
