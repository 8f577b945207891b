"""Keyframe events as JSON lines over TCP, read with the standard library alone (as Blender's own
Python would): connect to ``kfm monitor --events-tcp``, print each stream's skeleton and each
committed keyframe. The protocol: docs/protocol.md, "Events over TCP"."""

import argparse
import json
import socket
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=5572, help="the monitor's --events-tcp port (default 5572)")
    ap.add_argument("--count", type=int, default=0, help="stop after N keyframes (0: at the end of the streams)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the monitor and for each line")
    args = ap.parse_args()

    deadline = time.monotonic() + args.timeout
    while True:  # the monitor may still be starting
        try:
            sock = socket.create_connection((args.host, args.port), timeout=args.timeout)
            break
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                raise SystemExit(f"no monitor at {args.host}:{args.port} (kfm monitor --events-tcp)") from None
            time.sleep(0.2)
    keys, open_streams = 0, set()
    with sock, sock.makefile("r", encoding="utf-8") as lines:
        for line in lines:
            event = json.loads(line)
            if event["type"] == "skeleton":
                open_streams.add(event["stream"])
                print(f"{event['stream']}: {len(event['names'])} joints at {event['fps']:g} fps", flush=True)
            elif event["type"] == "keyframe":
                keys += 1
                print(f"{event['stream']}: keyframe at frame {event['seq']} ({event['time']:.3f} s)", flush=True)
            elif event["type"] == "end":
                open_streams.discard(event["stream"])
            if (args.count and keys >= args.count) or (event["type"] == "end" and not open_streams):
                break


if __name__ == "__main__":
    main()
