"""Fuzz targets: raw bytes in, "a clean error or a valid result" out; anything else raises.

One function per surface, shared by the property-based tests (tests/test_fuzz.py), the coverage-guided
fuzzer (``make fuzz``: tests/fuzz/run.py, atheris) and the replay of saved crash inputs
(tests/data/fuzz-crashes/<target>/), so a crash found once stays a regression test.

Input framing: ``asfamc`` takes the ASF and the AMC text separated by :data:`SPLIT`; ``wire`` takes a
first byte (even: ZeroMQ, odd: OSC) and, for ZeroMQ, message parts separated by :data:`SPLIT`; the
studios' protocols (``natnet``, ``mvn``, ``rokoko``, ``neuron``) take datagrams separated by :data:`SPLIT`,
fed in order to the protocol's receiver.
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np

SPLIT = b"\n--8<--\n"


def _check_motion(m) -> None:
    from replay.limits import MAX_FPS, MIN_FPS

    assert m.positions.shape == (m.n_frames, m.skeleton.n_joints, 3)
    assert np.isfinite(m.positions).all() and np.isfinite(m.rotations).all()
    assert MIN_FPS <= m.fps <= MAX_FPS
    assert math.isfinite(m.height) and m.height > 0


def bvh(data: bytes) -> None:
    from replay import MocapFormatError
    from replay.formats.bvh import parse_bvh

    text = data.decode("utf-8", errors="replace")
    try:
        m = parse_bvh(text, "fuzz.bvh")
    except MocapFormatError as e:
        assert "\n" not in str(e) and str(e).startswith("fuzz.bvh")
        return
    _check_motion(m)


def asfamc(data: bytes) -> None:
    from replay import MocapFormatError
    from replay.formats.asfamc import parse_asf, read_amc

    asf_bytes, _, amc_bytes = data.partition(SPLIT)
    try:
        asf = parse_asf(asf_bytes.decode("latin-1").splitlines(), "fuzz.asf")
    except MocapFormatError as e:
        assert "\n" not in str(e) and str(e).startswith("fuzz.asf")
        return
    fd, path = tempfile.mkstemp(suffix=".amc")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(amc_bytes)
        try:
            m = read_amc(path, asf)
        except MocapFormatError as e:
            assert "\n" not in str(e) and str(e).startswith(path)
            return
    finally:
        os.unlink(path)
    _check_motion(m)


def wire(data: bytes) -> None:
    from replay import wire
    from replay.wire import EndMessage, FrameMessage, FramesMessage, ProtocolError, SkeletonAssembler, SkeletonMessage

    if not data:
        return
    kind, body = data[0], data[1:]
    try:
        if kind % 2 == 0:
            parts = body.split(SPLIT)
            msg = wire.decode_zmq(parts)
            many = wire.decode_zmq_many([parts, parts])
            assert all(type(x) is type(msg) for x in many)
        else:
            asm = SkeletonAssembler()
            msg = None
            for dgram in body.split(SPLIT):
                msg = wire.decode_osc(dgram, asm) or msg
    except ProtocolError as e:
        assert "\n" not in str(e)
        return
    if isinstance(msg, (FrameMessage, FramesMessage)):
        assert np.isfinite(msg.positions).all() and msg.seq >= 0 and math.isfinite(msg.time)
        assert isinstance(msg, FrameMessage) or 1 <= len(msg.positions) <= wire.MAX_BATCH
        if msg.rotations is not None:  # unit quaternions, one per joint
            assert msg.rotations.shape[:-1] == msg.positions.shape[:-1]
            assert np.allclose(np.linalg.norm(msg.rotations, axis=-1), 1.0, atol=3e-3)
    elif isinstance(msg, SkeletonMessage):
        assert math.isfinite(msg.fps) and msg.metres_per_unit > 0 and np.isfinite(msg.skeleton.offsets).all()
    else:
        assert msg is None or isinstance(msg, EndMessage)


def _studio(kind: str, data: bytes) -> None:
    """Datagrams (separated by SPLIT) into the protocol's sans-IO receiver: each a clean error or
    read, and every message it makes valid."""
    from replay.wire import FrameMessage, ProtocolError, SkeletonMessage
    from replay.wire.natnet_client import NatNetDecoder
    from replay.wire.studio import MvnDecoder, NeuronDecoder, RokokoDecoder

    make = {"natnet": NatNetDecoder, "mvn": MvnDecoder, "rokoko": RokokoDecoder, "neuron": NeuronDecoder}
    decoder = make[kind](fps=120.0)
    out = []
    for k, datagram in enumerate(data.split(SPLIT)[:64]):
        out += decoder.feed(datagram, ("10.0.0.1", 9), float(k))
    out += decoder.tick(1e9)
    for e, _ in out:
        if isinstance(e, ProtocolError):
            assert "\n" not in str(e) and len(str(e)) < 400
    for msg, _ in out:
        if isinstance(msg, FrameMessage):
            assert np.isfinite(msg.positions).all() and msg.seq >= 0 and math.isfinite(msg.time)
            if msg.rotations is not None:
                assert np.allclose(np.linalg.norm(msg.rotations, axis=-1), 1.0, atol=3e-3)
        elif isinstance(msg, SkeletonMessage):
            assert np.isfinite(msg.skeleton.offsets).all() and math.isfinite(msg.fps)


def natnet(data: bytes) -> None:
    _studio("natnet", data)


def mvn(data: bytes) -> None:
    _studio("mvn", data)


def rokoko(data: bytes) -> None:
    _studio("rokoko", data)


def neuron(data: bytes) -> None:
    _studio("neuron", data)


TARGETS = {"bvh": bvh, "asfamc": asfamc, "wire": wire, "natnet": natnet, "mvn": mvn, "rokoko": rokoko, "neuron": neuron}
STUDIO = ("natnet", "mvn", "rokoko", "neuron")


def seeds(target: str) -> list[bytes]:
    """Valid inputs to start from: the demo clip (cut to 30 frames), a small ASF/AMC, real wire messages."""
    from pathlib import Path

    here = Path(__file__).resolve().parents[1]
    if target == "bvh":
        from replay.data import DEMO_CLIP

        lines = DEMO_CLIP.read_bytes().splitlines()
        at = next(i for i, line in enumerate(lines) if line.startswith(b"Frames:"))
        cut = lines[:at] + [b"Frames: 30"] + lines[at + 1 : at + 2 + 30]
        return [b"\n".join(cut) + b"\n"]
    if target == "asfamc":
        import sys

        sys.path.insert(0, str(here))
        from test_robust_files import ASF, amc_text

        return [ASF.format(length="0.45", axis="XYZ", leg="5").encode() + SPLIT + amc_text(4).encode()]
    if target == "wire":
        import sys

        sys.path.insert(0, str(here))
        import json

        from wire_garbage import END_HEADER, FRAME_HEADER, PAYLOAD, skeleton_header

        from replay import wire

        h = skeleton_header()
        zmq = [
            wire.encode_skeleton(h),
            [b"mocap.frame.walk", json.dumps(FRAME_HEADER).encode(), PAYLOAD],
            [b"mocap.end.walk", json.dumps(END_HEADER).encode()],
            wire.encode_frames("walk", 7, 3, 120.0, 99, np.zeros((3, 2, 3))),
            wire.encode_frame("walk", 7, 3, 120.0, 99, np.zeros((2, 3)), np.tile([0.0, 0, 0, 1], (2, 1))),
        ]
        osc = [
            wire.skeleton_osc(h, limit=300),
            [wire.frame_osc("walk", 7, 3, 120.0, 99, np.zeros((2, 3)))],
            [wire.end_osc("walk", 7, 3)],
            wire.frames_osc("walk", 7, 3, 120.0, 99, np.zeros((3, 2, 3))),
            [wire.frame_osc("walk", 7, 3, 120.0, 99, np.zeros((2, 3)), np.tile([0.0, 0, 0, 1], (2, 1)))],
            wire.frames_osc("walk", 7, 3, 120.0, 99, np.zeros((3, 2, 3)), np.tile([0.0, 0, 0, 1], (3, 2, 1))),
        ]
        return [b"\0" + SPLIT.join(m) for m in zmq] + [b"\1" + SPLIT.join(d) for d in osc]
    if target in STUDIO:
        import sys

        sys.path.insert(0, str(here))
        from studio_garbage import VALID

        valid = VALID[target]()
        return [SPLIT.join(valid), SPLIT.join(valid[:1] + valid[-1:] * 3), *valid]
    raise KeyError(target)
