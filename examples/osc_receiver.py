#!/usr/bin/env python3
"""Receive /keyframe OSC messages as a Max, Pd or TouchDesigner patch would, with python-osc.

python-osc is not one of kfm's own dependencies: `pip install python-osc` (make test installs it).

Each message carries plain typed arguments: stream (s), frame (i), time (f),
cluster (i), score (f).

    python examples/osc_receiver.py --port 9000 &
    kfm monitor --events-osc 127.0.0.1:9000 &
    kfm replay replay/data/cmu_16_15_mb75.bvh
"""

import argparse
import threading

from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=9000)
    parser.add_argument("--count", type=int, help="stop after this many keyframes")
    parser.add_argument("--timeout", type=float, default=60.0, help="stop after this many seconds without one")
    args = parser.parse_args(argv)

    seen = []
    done = threading.Event()

    def on_keyframe(address, stream, frame, time, cluster, score):
        print(f"{address} {stream}: frame {frame} at {time:.3f} s, cluster {cluster}, score {score:.3f}", flush=True)
        seen.append(frame)
        if args.count is not None and len(seen) >= args.count:
            done.set()

    dispatcher = Dispatcher()
    dispatcher.map("/keyframe", on_keyframe)
    server = BlockingOSCUDPServer((args.host, args.port), dispatcher)
    server.max_packet_size = 65535  # socketserver's default of 8192 silently drops bigger datagrams
    server.timeout = args.timeout
    print(f"listening for /keyframe on {args.host}:{server.server_address[1]}", flush=True)
    while not done.is_set():
        before = len(seen)
        server.handle_request()  # returns after one datagram or the timeout
        if len(seen) == before and args.count is not None and not done.is_set():
            print(f"no keyframe for {args.timeout:g} s")
            break
    server.server_close()
    return 0 if done.is_set() or args.count is None else 1


if __name__ == "__main__":
    raise SystemExit(main())
