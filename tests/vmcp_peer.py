"""vmcp (an independent VMC implementation, on osc4py3) as the tests' peer, in its own process
(osc4py3 keeps global state: one start per process).

    python tests/vmcp_peer.py receive PORT COUNT SECONDS   # prints "ready", then one JSON object:
                                                           # {bone: [[px, py, pz, qx, qy, qz, qw], ...]}
    python tests/vmcp_peer.py send PORT FRAMES.npz HZ      # sends every frame as one bundle, paced
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from vmcp.events import BoneTransformEvent
from vmcp.facades import on_receive
from vmcp.osc import OSC
from vmcp.osc.backend.osc4py3 import as_comthreads as backend
from vmcp.osc.typing import Message
from vmcp.protocol import bone_transform, root_transform
from vmcp.protocol import time as vmc_time
from vmcp.typing import Bone, CoordinateVector, Quaternion, Timestamp


def _deep_buffers() -> None:
    """Give the receiving sockets 8 MB of kernel buffer (SO_RCVBUFFORCE where allowed): on a busy
    machine osc4py3's reading thread can be off the CPU for longer than the default buffer lasts."""
    import socket

    from osc4py3 import oscchannel

    for channel in oscchannel.all_channels.values():
        sock = getattr(channel, "udpsock", None)
        if sock is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUFFORCE, 8 << 20)
        except (OSError, AttributeError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)


def receive(port: int, count: int, seconds: float) -> None:
    got: dict[str, list] = {}

    def received(event) -> None:
        p, q = event.position, event.rotation
        got.setdefault(str(event.joint.value), []).append([p.x, p.y, p.z, q.x, q.y, q.z, q.w])

    osc = OSC(backend)
    with osc.open():
        on_receive(osc.create_receiver("127.0.0.1", port, "kfm").open(), BoneTransformEvent, received)
        _deep_buffers()
        print("ready", flush=True)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and sum(map(len, got.values())) < count:
            osc.run()  # osc4py3's threads receive; run() dispatches what they queued
            time.sleep(0.001)
    print(json.dumps(got), flush=True)


def send(port: int, path: str, hz: float) -> None:
    data = np.load(path)
    bones, positions, rotations = [str(b) for b in data["bones"]], data["positions"], data["rotations"]
    osc = OSC(backend)
    with osc.open():
        out = osc.create_sender("127.0.0.1", port, "vmcp").open()
        t0 = time.perf_counter()
        for i in range(len(positions)):
            root = Message(*root_transform(CoordinateVector(0.0, 0.0, 0.0), Quaternion.identity()))
            moved = [
                Message(*bone_transform(Bone(b), CoordinateVector(*positions[i, k]), Quaternion(*rotations[i, k])))
                for k, b in enumerate(bones)
            ]
            out.send((root, *moved, Message(*vmc_time(Timestamp()))))
            osc.run()
            time.sleep(max(0.0, t0 + (i + 1) / hz - time.perf_counter()))


if __name__ == "__main__":
    if sys.argv[1] == "receive":
        receive(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))
    else:
        send(int(sys.argv[2]), sys.argv[3], float(sys.argv[4]))
