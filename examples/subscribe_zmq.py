#!/usr/bin/env python3
"""Print keyframe events from a kfm monitor with nothing but pyzmq and the documented protocol.

Another program needs only this: subscribe to topics starting with "keyframe.",
read [topic, JSON] messages, and the pose is a (J, 3) list in the event.

    kfm monitor --until-end &                   # events on tcp://127.0.0.1:5571; ends with the clip
    kfm replay replay/data/cmu_16_15_mb75.bvh &
    python examples/subscribe_zmq.py --count 5; wait
"""

import argparse
import json

import zmq  # the only dependency: no import of this project's packages


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--endpoint", default="tcp://127.0.0.1:5571", help="the monitor's events endpoint")
    parser.add_argument("--topic", default="keyframe.", help="topic prefix, e.g. keyframe.walk for one stream")
    parser.add_argument("--count", type=int, help="stop after this many events")
    parser.add_argument("--timeout", type=float, default=60.0, help="give up after this many seconds without one")
    args = parser.parse_args(argv)

    socket = zmq.Context.instance().socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.SUBSCRIBE, args.topic.encode())
    socket.connect(args.endpoint)
    seen = 0
    while args.count is None or seen < args.count:
        if not socket.poll(int(args.timeout * 1000)):  # every receive has a timeout
            print(f"no event for {args.timeout:g} s")
            return 1
        topic, header = socket.recv_multipart()[:2]
        event = json.loads(header)
        root = event["pose"][0]  # joint 0 is the skeleton's root
        print(
            f"{topic.decode()}: frame {event['seq']} at {event['time']:.3f} s, cluster {event['cluster']}, "
            f"root at ({root[0]:.1f}, {root[1]:.1f}, {root[2]:.1f})"
        )
        seen += 1
    socket.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
