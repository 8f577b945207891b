"""``kfm replay FILE``: stream a motion file over ZeroMQ or OSC, paced as if it came from a stage."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from replay.playback.pacing import DEFAULT_BATCH
from replay.wire.endpoints import DEFAULT_ZMQ
from replay.wire.messages import MAX_BATCH
from stream.cli.common import (
    NON_NEGATIVE,
    POSITIVE_INT,
    SPEED_HELP,
    UsageError,
    add_motion_args,
    endpoint_hint,
    load,
    zmq_endpoint,
)
from stream.cli.nats import NATS_HELP, add_nats_args, add_nats_flag, replay_over_nats
from stream.cli.studio import add_replay_args, replay_sender

__all__ = ["add_parser", "run"]

STUDIO_WORDS = {
    "natnet": "NatNet (Motive)",
    "mvn": "Xsens MVN",
    "rokoko": "Rokoko Studio Live",
    "neuron": "Axis Neuron BVH",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="stream a motion file over ZeroMQ or OSC as if it came from a stage",
        description="Send a motion file frame by frame, paced at its frame rate times --speed. "
        "Frame n leaves at t0 + n / (fps x speed).",
    )
    add_motion_args(p)
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--zmq",
        metavar="HOST:PORT",
        type=zmq_endpoint,
        default=DEFAULT_ZMQ,
        help=f"connect to a monitor over ZeroMQ here (default {DEFAULT_ZMQ.split('//')[1]}; a ZeroMQ URL too)",
    )
    where.add_argument("--osc", metavar="HOST:PORT", help="send OSC over UDP instead")
    where.add_argument(
        "--vmc",
        metavar="HOST:PORT",
        help="send VMC (Virtual Motion Capture) instead: the humanoid bones the joints map to, "
        "to an avatar app or kfm monitor --vmc",
    )
    where.add_argument(
        "--lsl",
        metavar="NAME",
        help="send as a Lab Streaming Layer outlet NAME instead (type MoCap, x/y/z per joint in metres)",
    )
    add_nats_flag(
        where,
        f"publish to {NATS_HELP}, where monitors anywhere share the streams (docs/scale.md)",
    )
    add_replay_args(where, p)
    p.add_argument(
        "--bone-map",
        metavar="FILE.json",
        help='with --vmc and the studios\' systems: {"joint name": "HumanBodyBone", ...} for joints the built-in '
        "table does not know",
    )
    p.add_argument(
        "--speed",
        type=NON_NEGATIVE,
        default=1.0,
        help=SPEED_HELP + " (default 1)",
    )
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument("--frames", type=POSITIVE_INT, metavar="N", help="stop after N frames")
    p.add_argument("--stream", default="mocap", help="stream name (default mocap)")
    p.add_argument(
        "--streams",
        type=POSITIVE_INT,
        metavar="N",
        help="with --nats: send the file as N streams side by side, named <stream>-00, <stream>-01, ..",
    )
    add_nats_args(p)
    p.add_argument(
        "--batch",
        type=POSITIVE_INT,
        default=DEFAULT_BATCH,
        metavar="N",
        help=f"frames due at once (--speed 0, or catching up after a stall) go out up to N in one message "
        f"(default {DEFAULT_BATCH}, at most {MAX_BATCH}; 1: a message per frame, for receivers of protocol version 1)",
    )
    p.add_argument(
        "--no-rotations",
        action="store_true",
        help="over ZeroMQ or OSC, send joint positions only (by default each frame carries every joint's local "
        "rotation too, which a recording keeps as a rotation BVH; VMC carries its bones' own, LSL positions)",
    )
    p.add_argument(
        "--wait",
        type=NON_NEGATIVE,
        default=5.0,
        metavar="S",
        help="seconds to wait for a ZeroMQ subscriber (a monitor) before sending; none by then is an "
        "error (default 5, room for a monitor started at the same moment; 0: send at once, to whoever listens)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from replay.playback import OscSender, Replayer, ZmqSender, terminal_progress
    from replay.wire.endpoints import parse_host_port

    if not args.nats and (
        args.streams is not None
        or args.partitions is not None
        or args.nats_retain is not None
        or args.nats_retain_bytes is not None
    ):
        raise UsageError("--streams, --partitions, --nats-retain and --nats-retain-bytes are for --nats")
    if args.batch > MAX_BATCH:
        raise UsageError(f"--batch {args.batch}: at most {MAX_BATCH} frames go in one message")
    m = load(args)
    if args.nats:
        return replay_over_nats(args, m)
    humanoid = args.vmc or args.natnet or args.mvn or args.rokoko or args.neuron
    if args.bone_map and not humanoid:
        raise UsageError("--bone-map is for --vmc, --natnet, --mvn, --rokoko and --neuron")
    from replay.bonemap import load_bone_map

    studio = replay_sender(args, m, load_bone_map(args.bone_map) if args.bone_map else None)
    if args.batch > MAX_BATCH:
        raise UsageError(f"--batch {args.batch}: at most {MAX_BATCH} frames go in one message")
    if args.lsl:
        try:
            from replay.playback import LslSender

            lsl_sender = LslSender(m, args.lsl)
        except (ImportError, RuntimeError):
            raise UsageError("--lsl needs pylsl: pip install 'keyframe-mocap[lsl]'") from None
        sender: Any = lsl_sender
    elif studio is not None:
        sender = studio
        kind = next(f for f in ("natnet", "mvn", "rokoko", "neuron") if getattr(args, f))
        print(
            f"kfm replay: as {STUDIO_WORDS[kind]}, {len(studio.body.bones)} bones: {' '.join(studio.body.bones)}",
            file=sys.stderr,
        )
    elif args.vmc:
        from replay.playback import VmcSender

        extra = load_bone_map(args.bone_map) if args.bone_map else None
        try:
            host, port = parse_host_port(args.vmc)
        except ValueError as e:
            raise UsageError(f"--vmc: {e}") from None
        try:
            vmc_sender = VmcSender(m, host, port, extra)
        except ValueError as e:
            raise UsageError(f"{args.file}: {e}") from None
        bones = vmc_sender.bones
        print(f"kfm replay: as VMC, {len(bones)} bones: {' '.join(bones)}", file=sys.stderr)
        if vmc_sender.map.missing:
            missing = vmc_sender.map.missing
            print(
                f"kfm replay: note: no joint of {args.file} stands for {', '.join(missing)}: the avatar's body is not "
                "whole (name those joints in --bone-map FILE.json)",
                file=sys.stderr,
            )
        if vmc_sender.map.guessed_sides:
            print(
                f"kfm replay: note: {args.file}'s joint names do not say left from right: told by its rest pose "
                "(toes forward, head up)",
                file=sys.stderr,
            )
        sender = vmc_sender
    elif args.osc:
        try:
            sender = OscSender(*parse_host_port(args.osc))
        except ValueError as e:
            raise UsageError(f"--osc: {e}") from None
        from replay import wire

        try:  # the protocol knows what fits a datagram
            wire.frame_osc(args.stream, 0, 0, m.fps, 0, m.positions[0])
        except ValueError as e:
            raise UsageError(f"{args.file}: {e}; use --zmq") from None
        if not args.no_rotations:
            try:
                wire.frame_osc(args.stream, 0, 0, m.fps, 0, m.positions[0], m.rotations[0])
            except ValueError as e:
                print(f"kfm replay: note: {e}: sending positions only (--zmq carries rotations)", file=sys.stderr)
                args.no_rotations = True
    else:
        import zmq

        try:
            sender = ZmqSender(args.zmq, block=args.speed == 0)
        except zmq.ZMQError as e:
            raise UsageError(f"--zmq {args.zmq}: {e}{endpoint_hint(args.zmq)}") from None
    replayer = Replayer(
        m,
        sender,
        stream=args.stream,
        speed=args.speed,
        loop=args.loop,
        frames=args.frames,
        batch=args.batch,
        rotations=isinstance(sender, (ZmqSender, OscSender)) and not args.no_rotations,
    )
    where = f"LSL outlet {args.lsl!r}" if args.lsl else (humanoid or args.osc or args.zmq)
    if args.natnet:
        where = f"udp://{studio.address[0]}:{studio.address[1]}"  # type: ignore[union-attr]
    print(
        f"kfm replay: {args.file} as stream {args.stream!r} (instance {replayer.instance}) to {where}, "
        f"{m.n_frames} frames at {m.fps:g} fps x {args.speed:g}{', looping' if args.loop else ''}",
        file=sys.stderr,
    )
    if args.wait > 0 and not sender.wait_for_subscriber(args.wait):
        sender.close(linger=0)
        raise UsageError(
            f"no monitor subscribed at {where} within {args.wait:g} s; start `kfm monitor` first, "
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
    # VMC, LSL and the studios' systems carry no skeleton message of the project's own
    skeletons = f"{stats.skeletons} skeleton messages, " if isinstance(sender, (ZmqSender, OscSender)) else ""
    print(
        f"kfm replay: sent {stats.frames} frames in {stats.elapsed:.3f} s ({stats.rate:,.0f} fr/s), "
        f"{skeletons}max lag {stats.max_lag * 1000:.2f} ms",
        file=sys.stderr,
    )
    return 0
