#!/usr/bin/env python3
"""Be a mocap source: send a skeleton, then frames (one per message, or many per message), then the end.

A program that has its frames one at a time (a live system at its rate) sends each as it comes;
one that has several at once (a buffer, a file, a burst after a stall) sends them together, one
header for all of them: the monitor takes many more frames a second that way, and its keys are
the same. Run a monitor first:

kfm monitor --until-end & python examples/send_frames.py replay/data/cmu_16_15_mb75.bvh --batch 32
"""

import argparse
import random

import zmq

from replay import load_motion, wire


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", help="a .bvh file or an .amc trial")
    parser.add_argument("--endpoint", default="tcp://127.0.0.1:5570", help="the monitor's mocap input")
    parser.add_argument("--batch", type=int, default=1, help="frames per message (1: one frame message each)")
    parser.add_argument("--stream", default="sender", help="stream name")
    args = parser.parse_args(argv)

    m = load_motion(args.file)
    instance = random.SystemRandom().randrange(1, 2**31)  # a new id for every start
    header = wire.skeleton_header(args.stream, instance, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    sid = header["skeleton_id"]
    context = zmq.Context()
    socket = context.socket(zmq.XPUB)  # the monitor binds; its subscription tells us it is there
    socket.setsockopt(zmq.XPUB_NODROP, 1)  # wait for room rather than drop, as a file sender may
    socket.connect(args.endpoint)
    if not socket.poll(10_000, zmq.POLLIN):
        parser.exit(2, f"send_frames.py: no monitor subscribed at {args.endpoint} within 10 s\n")
    socket.recv()
    socket.send_multipart(wire.encode_skeleton(header))
    for seq in range(0, m.n_frames, args.batch):
        block = m.positions[seq : seq + args.batch]
        if len(block) == 1:  # one frame: the version-1 message every receiver reads
            socket.send_multipart(wire.encode_frame(args.stream, instance, seq, m.fps, sid, block[0]))
        else:  # many: one "frames" message (protocol version 2)
            socket.send_multipart(wire.encode_frames(args.stream, instance, seq, m.fps, sid, block))
    socket.send_multipart(wire.encode_end(args.stream, instance, m.n_frames - 1))
    print(f"sent {m.n_frames} frames of {args.stream!r} in messages of up to {args.batch}")
    socket.close(linger=10_000)  # the queue gets up to 10 s to leave
    context.term()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
