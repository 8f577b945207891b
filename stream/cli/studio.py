"""The studios' systems on the command line: ``kfm monitor --natnet/--mvn/--rokoko/--neuron`` (their
sources) and ``kfm replay FILE --natnet/--mvn/--rokoko/--neuron`` (a file sent as each would)."""

from __future__ import annotations

import argparse

from replay.wire import mvn, natnet, neuron, rokoko
from stream.cli.common import FPS, UsageError, udp_address

__all__ = ["add_monitor_args", "add_replay_args", "replay_sender", "studio_sources"]

NATNET_VERSIONS = ("3.0", "3.1", "4.0", "4.1", "4.2")


def _server(text: str) -> tuple[str, int]:
    """``HOST[:PORT]`` of a NatNet server (its command port, 1510 if none)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, natnet.COMMAND_PORT
    return host, int(port) if port.isdigit() and 0 < int(port) < 65536 else _bad(text)


def _bad(text: str) -> int:
    raise argparse.ArgumentTypeError(f"{text!r}: expected HOST or HOST:PORT, the port from 1 to 65535")


def add_monitor_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--natnet",
        type=_server,
        nargs="?",
        const=("127.0.0.1", natnet.COMMAND_PORT),
        metavar="SERVER[:PORT]",
        help="also (or only) take the skeletons of OptiTrack Motive over NatNet from SERVER "
        f"(its command port {natnet.COMMAND_PORT} unless PORT; 127.0.0.1 if no value); unicast unless "
        "--natnet-multicast",
    )
    p.add_argument(
        "--natnet-multicast",
        nargs="?",
        const=natnet.MULTICAST_GROUP,
        metavar="GROUP",
        help=f"with --natnet: Motive multicasts its frames to GROUP ({natnet.MULTICAST_GROUP}, Motive's, if no value) "
        f"on port {natnet.DATA_PORT}",
    )
    p.add_argument(
        "--natnet-interface",
        default="0.0.0.0",
        metavar="ADDR",
        help="with --natnet-multicast: this machine's address on Motive's network (default: the kernel's choice)",
    )
    for flag, port, what in (
        ("--mvn", mvn.DEFAULT_PORT, "Xsens MVN's network streamer"),
        ("--rokoko", rokoko.DEFAULT_PORT, "Rokoko Studio Live's custom streaming (JSON v3)"),
        ("--neuron", neuron.DEFAULT_PORT, "Axis Neuron's BVH broadcast (binary)"),
    ):
        p.add_argument(
            flag,
            type=udp_address,
            nargs="?",
            const=(None, port),
            metavar="[HOST:]PORT",
            help=f"also (or only) take {what} on this UDP port ({port} if no value)",
        )
    p.add_argument(
        "--neuron-fps",
        type=FPS,
        metavar="HZ",
        help="with --neuron: its broadcast's frame rate (its datagrams carry no clock; default: estimated from "
        "a quarter of a second of arrivals, and said)",
    )
    p.add_argument(
        "--neuron-skeleton",
        metavar="FILE.bvh",
        help="with --neuron: the actor's BVH exported from Axis (needed for data without displacement; "
        "default: Axis Neuron's standard hierarchy)",
    )


def studio_sources(args: argparse.Namespace) -> list:
    """The configs of the studio sources the flags ask for."""
    from stream.sources import MvnConfig, NatNetConfig, NeuronConfig, RokokoConfig

    if args.natnet_multicast and not args.natnet:
        raise UsageError("--natnet-multicast is for --natnet SERVER")
    if (args.neuron_skeleton or args.neuron_fps) and args.neuron is None:
        raise UsageError("--neuron-skeleton and --neuron-fps are for --neuron")
    out: list = []
    if args.natnet:
        server, port = args.natnet
        out.append(NatNetConfig(server, port, args.bind, args.natnet_multicast, interface=args.natnet_interface))
    if args.mvn is not None:
        out.append(MvnConfig(args.mvn[1], args.mvn[0] or args.bind))
    if args.rokoko is not None:
        out.append(RokokoConfig(args.rokoko[1], args.rokoko[0] or args.bind))
    if args.neuron is not None:
        if args.neuron_skeleton:
            from replay import load_motion

            load_motion(args.neuron_skeleton)  # a bad file is one line and exit 2 now, not in the loop
        out.append(NeuronConfig(args.neuron[1], args.neuron[0] or args.bind, args.neuron_fps, args.neuron_skeleton))
    return out


def add_replay_args(where: argparse._MutuallyExclusiveGroup, p: argparse.ArgumentParser) -> None:
    where.add_argument(
        "--natnet",
        metavar="[HOST:]PORT",
        help="serve it as OptiTrack Motive would, over NatNet: answer clients on this command port "
        f"(Motive's is {natnet.COMMAND_PORT}) and send them the frames, unicast",
    )
    where.add_argument("--mvn", metavar="HOST:PORT", help="send it as Xsens MVN's network streamer would")
    where.add_argument("--rokoko", metavar="HOST:PORT", help="send it as Rokoko Studio Live's custom streaming would")
    where.add_argument("--neuron", metavar="HOST:PORT", help="send it as Axis Neuron's BVH broadcast would")
    p.add_argument(
        "--natnet-version",
        choices=NATNET_VERSIONS,
        default="4.1",
        help="with --natnet: the NatNet version to lay the packets out in (default 4.1)",
    )
    p.add_argument(
        "--rokoko-lz4", action="store_true", help="with --rokoko: LZ4-compressed, as newer Studio versions send"
    )
    p.add_argument(
        "--neuron-no-displacement",
        action="store_true",
        help="with --neuron: rotations only, the root's position (a receiver then needs the actor's BVH)",
    )


def replay_sender(args: argparse.Namespace, motion, extra):
    """The studio sender the flags ask for, or None; UsageError for a bad address or a body it cannot send."""
    from replay.playback.studio import MvnSender, NatNetServer, NeuronSender, RokokoSender
    from replay.wire import ProtocolError
    from replay.wire.endpoints import parse_host_port

    if args.rokoko_lz4 and not args.rokoko:
        raise UsageError("--rokoko-lz4 is for --rokoko")
    if args.neuron_no_displacement and not args.neuron:
        raise UsageError("--neuron-no-displacement is for --neuron")
    flag = next((f for f in ("natnet", "mvn", "rokoko", "neuron") if getattr(args, f)), None)
    if flag is None:
        return None
    text = getattr(args, flag)
    try:
        if flag == "natnet":
            host, port = ("127.0.0.1", int(text)) if text.isdigit() else parse_host_port(text)
        else:
            host, port = parse_host_port(text)
    except ValueError as e:
        raise UsageError(f"--{flag}: {e}") from None
    name = args.stream if args.stream != "mocap" else ("Skeleton" if flag == "natnet" else "Actor")
    try:
        if flag == "natnet":
            version = tuple(int(x) for x in args.natnet_version.split(".")) + (0, 0)
            return NatNetServer(motion, host, port, name, version, extra=extra)
        if flag == "mvn":
            return MvnSender(motion, host, port, name, extra=extra)
        if flag == "rokoko":
            return RokokoSender(motion, host, port, name, args.rokoko_lz4, extra=extra)
        return NeuronSender(motion, host, port, name, not args.neuron_no_displacement, extra=extra)
    except ProtocolError as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"--{flag} {text}: cannot bind it: {e.strerror or e}") from None
