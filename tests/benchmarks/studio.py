"""The studios' systems (``make bench``): per system, ``kfm replay --natnet/--mvn/--rokoko/--neuron``
paced at 120 Hz into a monitor that records the take; the rate it sustained, the latency it added,
what decoding a frame costs, and the recorded take against the source file. Prints each number and
writes the table into docs/benchmarks.md."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from record import Record

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("KFM_DATA", ROOT.parent / "shared" / "data"))
CLIP = DATA / "bvh" / "cmu_13_29.bvh"  # 31 joints, 4593 frames at 120 Hz
KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or "kfm"
RECORD = Record(
    "studio", "The studios' systems, each paced at 120 Hz through its own protocol into a recording monitor"
)
SYSTEMS = ("natnet", "mvn", "rokoko", "neuron")


def _names(kind: str, body) -> list[str]:
    return [f"Skeleton_{b}" for b in body.bones] if kind == "natnet" else list(body.bones)


def decode_cost(kind: str, motion, frames: int = 2000, run: int = 1) -> float:
    """Microseconds per frame of the sans-IO receiver (decode, checks, messages), fed datagrams in
    runs of ``run``: 1 as a paced stream's receive calls take them, more when they queue up."""
    from replay.playback import studio
    from replay.wire import mvn, natnet, neuron, rokoko
    from replay.wire.natnet_client import NatNetDecoder
    from replay.wire.studio import MvnDecoder, NeuronDecoder, RokokoDecoder

    if kind == "natnet":
        s = studio.NatNetServer(motion, "127.0.0.1", 0)
        s.close()
        b = s.body
        datagrams = [
            natnet.encode_frame(k, [(1, s.bone_ids, b.local_pos[k], b.local_rot[k])], k / 120, s.version)
            for k in range(frames)
        ]
        r = NatNetDecoder(fps=120.0)
        r.datagram(natnet.encode_server_info("Motive", (3, 1, 0, 0), s.version), ("127.0.0.1", 1510), 0.0)
        r.datagram(s.model, ("127.0.0.1", 1510), 0.0)

        def feed(d, t):
            r.datagram(d, ("127.0.0.1", 1510), t)
    else:
        sender = {"mvn": studio.MvnSender, "rokoko": studio.RokokoSender, "neuron": studio.NeuronSender}[kind](
            motion, "127.0.0.1", 9
        )
        sender.close()
        b = sender.body
        if kind == "mvn":
            datagrams = [
                mvn.encode_pose(k, k / 120, 0, sender.ids, b.world_pos[k], b.world_rot[k]) for k in range(frames)
            ]
            r = MvnDecoder(fps=120.0)
        elif kind == "rokoko":
            datagrams = [
                rokoko.encode(120, k / 120, [("A", b.bones, b.world_pos[k], b.world_rot[k])]) for k in range(frames)
            ]
            r = RokokoDecoder(fps=120.0)
        else:
            datagrams = [neuron.encode_values(0, "A", k, sender.values[k], True) for k in range(frames)]
            r = NeuronDecoder(fps=120.0)

        def feed(d, t):
            r.datagram(d, ("127.0.0.1", 9), t)

    t0 = time.perf_counter()
    for k, d in enumerate(datagrams):
        feed(d, k / 120)
        if k % run == run - 1:
            r.messages()
    r.messages()
    return (time.perf_counter() - t0) / frames * 1e6


def paced(kind: str, motion, frames: int) -> tuple[bool, str, str]:
    """The replay paced into a recording monitor: the row's value and whether it met its goal."""
    from replay import read_bvh
    from replay.kinematics import forward_kinematics
    from replay.playback import studio
    from stream.loop import LoopConfig, ServingThread
    from stream.sinks import RecorderConfig
    from stream.sources import MvnConfig, NatNetConfig, NeuronConfig, RokokoConfig

    folder = tempfile.mkdtemp(prefix=f"kfm-bench-{kind}-")
    replay_args = [KFM, "replay", str(CLIP), "--speed", "1", "--frames", str(frames)]
    server = None
    if kind == "natnet":
        server = subprocess.Popen([*replay_args, "--natnet", "0", "--wait", "60"], stderr=subprocess.PIPE, text=True)
        line = ""
        while "to udp://" not in line:
            line = server.stderr.readline()
            assert line, "kfm replay --natnet ended"
        port = int(re.search(r"to udp://127\.0\.0\.1:(\d+)", line).group(1))
        sources: list = [NatNetConfig(command_port=port, fps=120.0)]
    else:
        # the clip's rate given, as the VMC row does: the steady state's latency, not the first 30 frames'
        # wait for an estimate (a quarter of a second at 120 Hz, once per stream)
        sources = [{"mvn": MvnConfig, "rokoko": RokokoConfig, "neuron": NeuronConfig}[kind](0, fps=120.0)]
    serving = ServingThread(None, sources, [RecorderConfig(folder)], LoopConfig(until_end=True, stats_every=0))
    bound = serving.start(60)
    if server is None:
        server = subprocess.Popen(
            [*replay_args, f"--{kind}", f"127.0.0.1:{bound[kind]}"], stderr=subprocess.PIPE, text=True
        )
    server.communicate(timeout=frames / 120 + 120)
    serving.join(120)
    serving.stop()
    m = serving.monitor
    c = m.counts
    s = next(iter(m.streams.values()))
    rate = (s.frames - 1) / (s.last_time - s.first_time)
    p50, p99 = m.latency.quantile(0.5), m.latency.quantile(0.99)
    # the take against the file: the humanoid bones the sender sent, where the file has them
    sender = (
        studio.NatNetServer(motion, "127.0.0.1", 0)
        if kind == "natnet"
        else {"mvn": studio.MvnSender, "rokoko": studio.RokokoSender, "neuron": studio.NeuronSender}[kind](
            motion, "127.0.0.1", 9
        )
    )
    sender.close()
    body = sender.body
    (path,) = Path(folder).glob("*.bvh")
    take = read_bvh(path)
    rows = [take.skeleton.index(n) for n in _names(kind, body)]
    n = min(take.n_frames, frames)
    got = take.positions[:n, rows] * take.metres_per_unit
    height = motion.height * motion.metres_per_unit
    position = np.abs(got - body.world_pos[:n]).max() / height
    _, world = forward_kinematics(take.skeleton.parents, take.translations[:n], take.rotations[:n])
    dots = np.clip(np.abs(np.sum(world[:, rows] * body.world_rot[:n], axis=-1)), 0.0, 1.0)
    angle = float(np.degrees(2 * np.arccos(dots.min())))
    shutil.rmtree(folder, ignore_errors=True)
    good = c.frames == frames and c.gaps == 0 and c.decode_errors == 0 and take.n_frames == frames
    good &= position < 1e-3 and angle < 0.1
    value = (
        f"{rate:,.1f} fr/s, {p50 * 1e3:.2f} / {p99 * 1e3:.2f} ms; take: {take.n_frames} frames, "
        f"{position:.1e} of height, {angle:.3f} deg"
    )
    return good, value, f"{c.frames} frames, {c.gaps} gaps, {c.decode_errors} errors"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="5 s per system, not 20")
    args = ap.parse_args()
    from replay import read_bvh
    from stream.live.processor import warm_up

    warm_up()
    motion = read_bvh(CLIP)
    frames = int((5 if args.quick else 20) * 120)
    ok = True
    for kind in SYSTEMS:
        # the best of three: the receiver's own cost, not the machine's other work
        cost = min(decode_cost(kind, motion) for _ in range(3))
        queued = min(decode_cost(kind, motion, run=32) for _ in range(3))
        good, value, counts = paced(kind, motion, frames)
        ok &= RECORD.report(
            f"{kind} at 120 Hz, {frames / 120:g} s: frames/s, latency p50 / p99; take vs file", value,
            "every frame, < 0.1% / 0.1 deg", good,
        )  # fmt: skip
        RECORD.report(
            f"  {kind}: decode per frame, one at a time / 32 queued; counts", f"{cost:.0f} / {queued:.0f} us; {counts}"
        )
    if not args.quick:
        RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
