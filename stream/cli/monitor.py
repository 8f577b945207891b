"""``kfm monitor``: pick the keyframes of live streams and publish them as events."""

from __future__ import annotations

import argparse
import sys

from replay.wire.endpoints import DEFAULT_EVENTS, DEFAULT_ZMQ
from replay.wire.vmc import DEFAULT_PORT as VMC_PORT
from stream.cli.common import (
    FPS,
    NON_NEGATIVE,
    POSITIVE,
    UsageError,
    add_processor_args,
    add_selector_args,
    endpoint_hint,
    event_line,
    note_once,
    processor_config,
    udp_address,
    zmq_endpoint,
)
from stream.cli.nats import NATS_HELP, add_nats_args, add_nats_flag, needs_nats, retention
from stream.cli.studio import add_monitor_args, studio_sources
from stream.cli.viewing import RERUN_HELP, rerun_mode
from stream.live.events import LiveEvent
from stream.live.ports import AdapterConfig
from stream.loop import LoopConfig
from stream.sinks.tcp import DEFAULT_PORT as TCP_EVENTS_PORT

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor",
        help="pick keyframes of live streams and publish them as events",
        description="Receive mocap streams, run one live keyframe processor per stream, publish "
        "keyframe events. Counts print every --stats-every seconds and at exit.",
    )
    _input_flags(p)
    _output_flags(p)
    add_nats_flag(
        p,
        f"take streams from {NATS_HELP}, sharing them with the other monitors there, and publish the "
        "events there too (docs/scale.md)",
    )
    add_nats_args(p, lease=True)
    add_monitor_args(p)
    add_processor_args(p)
    _loop_flags(p)
    add_selector_args(p)
    p.add_argument(
        "--rerun",
        nargs="+",
        metavar="MODE",
        help=f"show it in Rerun: {RERUN_HELP} (the default: none)",
    )
    p.set_defaults(run=run)


def _input_flags(p: argparse.ArgumentParser) -> None:
    """Where the monitor takes streams from: ZeroMQ, OSC, VMC, LSL."""
    p.add_argument(
        "--zmq",
        metavar="HOST:PORT",
        type=zmq_endpoint,
        help=f"listen for mocap over ZeroMQ here (default {DEFAULT_ZMQ.split('//')[1]} unless another input is given; "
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


def _output_flags(p: argparse.ArgumentParser) -> None:
    """Where the events (and recordings) go, and where the UDP inputs listen."""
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
        help="where the UDP inputs (OSC, VMC, MVN, Rokoko, Neuron, NatNet's replies) listen (default 127.0.0.1; "
        "0.0.0.0 for senders on the LAN)",
    )
    p.add_argument(
        "--events",
        metavar="HOST:PORT",
        type=zmq_endpoint,
        help=f"publish the events over ZeroMQ here (default {DEFAULT_EVENTS.split('//')[1]}, none with --nats; "
        "port 0: any free one; '' for none)",
    )
    p.add_argument("--events-osc", metavar="HOST:PORT", help="also send /keyframe OSC messages there")
    p.add_argument(
        "--events-tcp",
        type=udp_address,
        nargs="?",
        const=(None, TCP_EVENTS_PORT),
        metavar="[HOST:]PORT",
        help=f"also serve the skeletons and events as JSON lines over TCP here ({TCP_EVENTS_PORT} if no value; "
        "what Blender's add-on and other standard-library clients read)",
    )


def _loop_flags(p: argparse.ArgumentParser) -> None:
    """How long the loop runs and what it says."""
    p.add_argument(
        "--stats-every",
        type=NON_NEGATIVE,
        default=LoopConfig.stats_every,
        metavar="S",
        help=f"seconds between count lines (0: at exit; default {LoopConfig.stats_every:g})",
    )
    p.add_argument(
        "--print-events",
        action="store_true",
        help="also print events as JSON lines (without their poses: kfm listen --pose has them)",
    )
    p.add_argument("--until-end", action="store_true", help="exit when every stream seen has ended")
    p.add_argument(
        "--idle-exit",
        type=POSITIVE,
        metavar="S",
        help="exit after S seconds without input (counted from the start until input comes)",
    )


def adapter_configs(args: argparse.Namespace) -> tuple[list[AdapterConfig], list[AdapterConfig]]:
    """The flags as the configs of the sources and the sinks they ask for (UsageError for flags
    that do not go together)."""
    from replay.wire.endpoints import parse_host_port
    from stream.sinks import LslMarkersConfig, OscEventsConfig, RecorderConfig, TcpEventsConfig, ZmqEventsConfig
    from stream.sources import LslConfig, OscConfig, VmcConfig, ZmqConfig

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
    studio = studio_sources(args)
    if args.nats:
        needs_nats()
    elif args.partitions is not None or args.nats_retain is not None or args.nats_retain_bytes is not None:
        raise UsageError("--partitions, --nats-retain and --nats-retain-bytes are for --nats")
    udp_only = osc is not None or vmc is not None or args.lsl is not None or bool(studio) or bool(args.nats)
    sources: list[AdapterConfig] = []
    sinks: list[AdapterConfig] = []
    zmq_in = args.zmq if args.zmq else (None if udp_only else DEFAULT_ZMQ)
    if zmq_in:
        sources.append(ZmqConfig(zmq_in))
    if osc is not None:
        sources.append(OscConfig(osc[1], osc[0] or args.bind))
    if vmc is not None:
        sources.append(VmcConfig(vmc[1], vmc[0] or args.bind, args.vmc_stream, args.vmc_fps))
    if args.lsl is not None:
        sources.append(LslConfig(args.lsl or None, args.skeleton))
    sources += studio
    if args.nats:
        from stream.cluster import NatsConfig, NatsEventsConfig

        sources.append(NatsConfig(args.nats, args.partitions, args.lease, retention(args)))
        sinks.append(NatsEventsConfig(args.nats))
    events = args.events if args.events is not None else ("" if args.nats else DEFAULT_EVENTS)
    if events:
        sinks.append(ZmqEventsConfig(events))
    if args.events_osc:
        try:
            host, port = parse_host_port(args.events_osc)
        except ValueError as e:
            raise UsageError(f"--events-osc: {e}") from None
        sinks.append(OscEventsConfig(port, host))
    if args.events_lsl:
        sinks.append(LslMarkersConfig(args.events_lsl))
    if args.events_tcp is not None:
        sinks.append(TcpEventsConfig(args.events_tcp[1], args.events_tcp[0] or "127.0.0.1"))
    if args.record:
        sinks.append(RecorderConfig(args.record, args.export_gltf))
    return sources, sinks


def run(args: argparse.Namespace) -> int:
    import threading

    import zmq

    from stream.live.model import ThreadFitter
    from stream.live.monitor import Monitor
    from stream.loop import open_adapters, serve
    from stream.roles import Roles
    from stream.view.adapter import RerunConfig
    from stream.view.viewer import RerunArgumentError

    source_configs, sink_configs = adapter_configs(args)
    config = processor_config(args)
    mode, arg = rerun_mode(args.rerun)
    if mode != "none":  # the view: a sink like the others, opened first and closed by the loop within a bound
        # (half a second for the viewer at the end: a stop must end the monitor within 2 s)
        sink_configs.insert(0, RerunConfig(mode, arg, config, close_timeout=0.5))
    # over NATS a stop hands the streams to the other monitors instead of ending them
    loop = LoopConfig(args.stats_every, args.until_end, args.idle_exit, end_at_stop=not args.nats)

    def warn(line: str) -> None:
        print(f"kfm monitor: {line}", file=sys.stderr, flush=True)

    def print_events(events: list[LiveEvent]) -> None:
        for e in events:
            print(event_line(e.to_json()), flush=True)

    stop = threading.Event()  # set by Ctrl-C or SIGTERM: serve() then winds down (what is queued, counted)
    sources: list = []
    sinks: list = []
    try:
        try:
            sources, sinks = open_adapters(source_configs, sink_configs, zmq.Context.instance(), warn)
        except RerunArgumentError as e:
            raise UsageError(str(e)) from None
        except ConnectionError as e:  # no NATS server there
            raise UsageError(f"--nats: {e}; start nats-server -js there, or give its URL") from None
        except (OSError, zmq.ZMQError) as e:
            raise UsageError(_socket_problem(e, source_configs, sink_configs)) from None
        except ValueError as e:  # the NATS frames stream is not as the flags say
            raise UsageError(f"--nats {args.nats}: {e}") from None
        roles = Roles.of(sinks, warn)
        fitter = ThreadFitter()  # the refits, off the frame path: the loop's thread, closed with it
        monitor = Monitor(config, fitter=fitter)  # serve makes it watched when the roles hold a view
        said = f"listening on {listening([*sources, *sinks])}"  # said once warm, a signal stopping the loop
        try:
            serve(
                monitor,
                sources,
                sinks,
                loop,
                stop,
                also=print_events if args.print_events else None,
                roles=roles,
                started=lambda: warn(said),
            )
        finally:
            fitter.close()
    except KeyboardInterrupt:  # before the loop started, or as it closed: what is open is closed (twice is harmless)
        for adapter in [*sources, *sinks]:
            adapter.close()
    return 0


#: How the start line names each adapter: as its flag does.
_WORDS = {"osc_port": "osc", "vmc_port": "vmc", "events_osc": "events-osc", "events_lsl": "events-lsl"}
_WORDS |= {"events_tcp": "events-tcp"}


def listening(adapters) -> str:
    """Where each adapter is, as a user names it: ``zmq tcp://127.0.0.1:5570, vmc udp://127.0.0.1:39539,
    events tcp://127.0.0.1:5571, ...`` (UDP sockets as udp:// URLs, LSL streams and folders by name)."""
    out = []
    for a in adapters:
        address = a.address
        sock = getattr(a, "socket", None)
        if isinstance(address, int) and sock is not None:  # a bound UDP port
            address = f"udp://{sock.getsockname()[0]}:{address}"
        elif isinstance(address, tuple):  # where a UDP sender sends
            address = f"udp://{address[0]}:{address[1]}"
        out.append(f"{_WORDS.get(a.name, a.name)} {address}")
    return ", ".join(out)


def _socket_problem(e: Exception, sources: list[AdapterConfig], sinks: list[AdapterConfig]) -> str:
    """One line for a socket the monitor could not open, saying what to do about it."""
    import errno
    import re

    from stream.sinks import ZmqEventsConfig
    from stream.sources import OscConfig, VmcConfig, ZmqConfig

    text = str(e)
    in_use = getattr(e, "errno", None) == errno.EADDRINUSE or "in use" in text
    if in_use:
        where = re.search(r"addr='(?:tcp://)?([^']+)'", text)
        if where:  # a ZeroMQ socket
            what, flags = where.group(1), "--zmq HOST:PORT and --events HOST:PORT"
        else:  # a UDP port
            ports = [f"UDP {c.port}" for c in sources if isinstance(c, (OscConfig, VmcConfig))]
            what, flags = " or ".join(ports) or "a port", "--osc [HOST:]PORT and --vmc [HOST:]PORT"
        return (
            f"cannot listen on {what}: it is in use, most likely by another kfm monitor; move this one with "
            f"{flags} (port 0 takes free ones and says which), or stop the other"
        )
    endpoints = [c.endpoint for c in [*sources, *sinks] if isinstance(c, (ZmqConfig, ZmqEventsConfig))]
    hint = "".join(endpoint_hint(x) for x in endpoints)
    return f"cannot open sockets: {text}{hint}"


def _have_pylsl() -> bool:
    try:
        from replay.wire.lsl import load_pylsl

        load_pylsl()
    except (ImportError, RuntimeError):  # RuntimeError: pylsl without its liblsl
        return False
    return True
