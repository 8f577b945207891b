"""``kfm monitor``: pick the keyframes of live streams and publish them as events."""

from __future__ import annotations

import argparse
import json
import sys

from replay.wire.endpoints import DEFAULT_ZMQ
from replay.wire.vmc import DEFAULT_PORT as VMC_PORT
from stream.cli.common import (
    FPS,
    NON_NEGATIVE,
    POSITIVE,
    UsageError,
    add_processor_args,
    add_selector_args,
    endpoint_hint,
    note_once,
    processor_config,
    udp_address,
    zmq_endpoint,
)
from stream.cli.viewing import close_rerun, rerun_sink
from stream.live.events import LiveEvent
from stream.server import DEFAULT_EVENTS, ServerConfig

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor",
        help="pick keyframes of live streams and publish them as events",
        description="Receive mocap streams, run one live keyframe processor per stream, publish "
        "keyframe events. Counts print every --stats-every seconds and at exit.",
    )
    p.add_argument(
        "--zmq",
        metavar="HOST:PORT",
        type=zmq_endpoint,
        help=f"listen for mocap over ZeroMQ here (default {DEFAULT_ZMQ.split('//')[1]} unless --osc, --vmc or --lsl; "
        "port 0: any free one, said at start; a ZeroMQ URL such as ipc://PATH too)",
    )
    p.add_argument(
        "--osc",
        type=udp_address,
        metavar="[HOST:]PORT",
        help="also (or only) take OSC input on this UDP port (on --bind's address unless HOST)",
    )
    p.add_argument("--osc-port", type=udp_address, dest="osc_old", help=argparse.SUPPRESS)  # the earlier --osc
    p.add_argument(
        "--vmc",
        type=udp_address,
        nargs="?",
        const=(None, VMC_PORT),
        metavar="[HOST:]PORT",
        help=f"also (or only) take VMC (Virtual Motion Capture) on this UDP port ({VMC_PORT} if no value)",
    )
    p.add_argument(
        "--vmc-port", type=udp_address, nargs="?", const=(None, VMC_PORT), dest="vmc_old", help=argparse.SUPPRESS
    )
    p.add_argument("--vmc-stream", metavar="NAME", help="the VMC sender's stream name (default vmc-HOST-PORT)")
    p.add_argument(
        "--vmc-fps",
        type=FPS,
        metavar="HZ",
        help="the VMC senders' frame rate (default: estimated from their first frames, and said)",
    )
    p.add_argument(
        "--lsl",
        nargs="?",
        const="",
        metavar="NAME",
        help="also (or only) take Lab Streaming Layer MoCap streams: the one named NAME, or every one",
    )
    p.add_argument(
        "--skeleton",
        metavar="FILE",
        help="with --lsl: the hierarchy (a .bvh or .amc) for streams whose description has none",
    )
    p.add_argument("--events-lsl", metavar="NAME", help="also send keyframe events as an LSL marker stream NAME")
    p.add_argument(
        "--record",
        metavar="DIR",
        help="write every stream as it comes to DIR/<stream>.bvh, and its events to DIR/<stream>.keys.jsonl",
    )
    p.add_argument(
        "--export-gltf",
        action="store_true",
        help="with --record: when a stream ends, its keyed glTF beside the BVH (DIR/<stream>.glb)",
    )
    p.add_argument(
        "--bind",
        metavar="ADDR",
        default="127.0.0.1",
        help="where the UDP inputs (OSC, VMC) listen (default 127.0.0.1; 0.0.0.0 for senders on the LAN)",
    )
    p.add_argument(
        "--events",
        metavar="HOST:PORT",
        type=zmq_endpoint,
        default=DEFAULT_EVENTS,
        help=f"publish the events over ZeroMQ here (default {DEFAULT_EVENTS.split('//')[1]}; port 0: any free one; "
        "'' for none)",
    )
    p.add_argument("--events-osc", metavar="HOST:PORT", help="also send /keyframe OSC messages there")
    add_processor_args(p)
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
    add_selector_args(p)
    p.add_argument(
        "--rerun",
        nargs="+",
        metavar="MODE",
        help="show it in Rerun: spawn [PORT] | save PATH | serve [PORT] | connect [URL] | none (the default)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from replay.wire.endpoints import DEFAULT_ZMQ, parse_host_port
    from stream.live.monitor import Monitor
    from stream.server import serve

    events_osc = None
    if args.events_osc:
        try:
            events_osc = parse_host_port(args.events_osc)
        except ValueError as e:
            raise UsageError(f"--events-osc: {e}") from None
    if (args.lsl is not None or args.events_lsl) and not _have_pylsl():
        raise UsageError("--lsl and --events-lsl need pylsl: pip install 'keyframe-mocap[lsl]'")
    if args.export_gltf and not args.record:
        raise UsageError("--export-gltf is for --record DIR")
    if args.skeleton and args.lsl is None:
        raise UsageError("--skeleton is for --lsl streams")
    for old, new, value in (("--osc-port", "--osc", args.osc_old), ("--vmc-port", "--vmc", args.vmc_old)):
        if value is not None:
            note_once(f"{old} PORT is now {new} [HOST:]PORT, as kfm replay spells it")
    osc = args.osc or args.osc_old
    vmc = args.vmc or args.vmc_old
    udp_only = osc is not None or vmc is not None or args.lsl is not None
    zmq_in = args.zmq if args.zmq else (None if udp_only else DEFAULT_ZMQ)
    cfg = ServerConfig(
        zmq=zmq_in,
        osc_port=None if osc is None else osc[1],
        osc_host=(osc[0] if osc and osc[0] else args.bind),
        vmc_port=None if vmc is None else vmc[1],
        vmc_host=vmc[0] if vmc and vmc[0] else None,
        vmc_stream=args.vmc_stream,
        vmc_fps=args.vmc_fps,
        lsl=args.lsl,
        lsl_skeleton=args.skeleton,
        events_lsl=args.events_lsl,
        record=args.record,
        export_gltf=args.export_gltf,
        events=args.events or None,
        events_osc=events_osc,
        stats_every=args.stats_every,
        until_end=args.until_end,
        idle_exit=args.idle_exit,
    )
    config = processor_config(args)
    rec, sink = rerun_sink(args)
    monitor = Monitor(config, warn=lambda line: print(f"kfm monitor: {line}", file=sys.stderr, flush=True), sink=sink)

    def ready(bound: dict) -> None:
        print(
            f"kfm monitor: listening on {', '.join(f'{k} {v}' for k, v in bound.items())}", file=sys.stderr, flush=True
        )

    def print_events(events: list[LiveEvent]) -> None:
        for e in events:
            print(json.dumps({k: v for k, v in e.to_json().items() if k != "pose"}), flush=True)

    import threading

    import zmq

    stop = threading.Event()  # set by Ctrl-C or SIGTERM: serve() then winds down (what is queued, counted)
    interrupted = False
    try:
        serve(monitor, cfg, stop, ready=ready, also=print_events if args.print_events else None)
    except KeyboardInterrupt:  # before the loop started
        interrupted = True
    except (OSError, zmq.ZMQError) as e:
        raise UsageError(_socket_problem(e, cfg)) from None
    finally:
        close_rerun(rec, sink, timeout=0.5 if interrupted or stop.is_set() else None)
    return 0


def _socket_problem(e: Exception, cfg: ServerConfig) -> str:
    """One line for a socket the monitor could not open, saying what to do about it."""
    import errno
    import re

    text = str(e)
    in_use = getattr(e, "errno", None) == errno.EADDRINUSE or "in use" in text
    if in_use:
        where = re.search(r"addr='(?:tcp://)?([^']+)'", text)
        if where:  # a ZeroMQ socket
            what, flags = where.group(1), "--zmq HOST:PORT and --events HOST:PORT"
        else:  # a UDP port
            ports = [f"UDP {p}" for p in (cfg.osc_port, cfg.vmc_port) if p is not None]
            what, flags = " or ".join(ports) or "a port", "--osc [HOST:]PORT and --vmc [HOST:]PORT"
        return (
            f"cannot listen on {what}: it is in use, most likely by another kfm monitor; move this one with "
            f"{flags} (port 0 takes free ones and says which), or stop the other"
        )
    hint = "".join(endpoint_hint(x) for x in (cfg.zmq, cfg.events) if x)
    return f"cannot open sockets: {text}{hint}"


def _have_pylsl() -> bool:
    try:
        from replay.wire.lsl import load_pylsl

        load_pylsl()
    except (ImportError, RuntimeError):  # RuntimeError: pylsl without its liblsl
        return False
    return True
