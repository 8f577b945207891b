"""The studios' protocols: one valid datagram of each kind (the fuzzers' seeds) and malformed ones, a
class of mistake each (shared by the adapter contract, the receivers' tests and the fuzz targets)."""

from __future__ import annotations

import json
import struct

import lz4.frame
import numpy as np

from replay.wire import mvn, natnet, neuron, rokoko

V41 = (4, 1, 0, 0)
_BONES = [
    natnet.BoneDescription("Bob_Hip", 1, 0, (0.0, 1.0, 0.0)),
    natnet.BoneDescription("Bob_Ab", 2, 1, (0.0, 0.1, 0.0)),
]
SKELETONS = [natnet.SkeletonDescription("Bob", 1, tuple(_BONES))]


def natnet_frame(k: int = 0, version=V41, others: bool = False, positions=None) -> bytes:
    p = np.array([[0.0, 1.0, 0.0], [0.0, 0.1, 0.0]]) if positions is None else positions
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(p), 1))
    return natnet.encode_frame(k, [(1, (1 << 16) | np.arange(1, len(p) + 1), p, q)], k / 120, version, others)


def natnet_valid() -> list[bytes]:
    """The server's side of a session: info, descriptions, frames (NatNet 4.1)."""
    return [
        natnet.encode_server_info("Motive", (3, 1, 0, 0), V41),
        natnet.encode_model(SKELETONS, V41),
        natnet_frame(0),
        natnet_frame(1, others=True),
    ]


def natnet_garbage() -> dict[str, bytes]:
    frame = natnet_frame(0)
    return {
        "short": b"\x07\x00",
        "size field wrong": frame[:2] + struct.pack("<H", 9) + frame[4:],
        "unknown message": natnet.packet(77, b"x"),
        "old version": natnet.encode_server_info("Motive", (2, 0, 0, 0), (2, 10, 0, 0)),
        "truncated frame": natnet.packet(natnet.NAT_FRAMEOFDATA, frame[4:-9]),
        "huge count": natnet.packet(natnet.NAT_FRAMEOFDATA, struct.pack("<ii", 1, 2**30) + b"\0" * 40),
        "description size wrong": natnet.packet(
            natnet.NAT_MODELDEF, struct.pack("<iii", 1, 2, 400) + b"Bob\0" + b"\0" * 8
        ),
    }


def mvn_valid() -> list[bytes]:
    ids = np.array([1, 2, 16])
    p = np.array([[0.0, 1.0, 0.0], [0.0, 1.1, 0.0], [0.1, 0.9, 0.0]])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    return [
        mvn.encode_meta(0, "Ann"),
        mvn.encode_scale(0, {1: "Pelvis", 2: "L5", 16: "RightUpperLeg"}, p),
        mvn.encode_pose(5, 0.05, 0, ids, p, q),
        mvn.encode_pose(6, 0.06, 0, ids, p, None),
    ]


def mvn_garbage() -> dict[str, bytes]:
    pose = mvn.encode_pose(5, 0.05, 0, np.array([1]), np.zeros((1, 3)), np.array([[0.0, 0, 0, 1]]))
    nan = bytearray(pose)
    nan[mvn.HEADER.size + 4 : mvn.HEADER.size + 8] = struct.pack(">f", float("nan"))
    return {
        "short": b"MXTP02",
        "not MXTP": b"XXXX02" + pose[6:],
        "size field wrong": pose[:22] + struct.pack(">H", 9) + pose[24:],
        "items disagree": pose[:11] + bytes([3]) + pose[12:],
        "unknown segment": mvn.encode_pose(5, 0.05, 0, np.array([99]), np.zeros((1, 3)), np.array([[0.0, 0, 0, 1]])),
        "nan": bytes(nan),
        "no root": mvn.encode_pose(5, 0.05, 0, np.array([2, 16]), np.zeros((2, 3)), np.tile([0.0, 0, 0, 1], (2, 1))),
    }


def rokoko_valid() -> list[bytes]:
    p = np.array([[0.0, 1.0, 0.0], [0.0, 1.1, 0.0]])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    actors = [("Ann", ("hip", "spine"), p, q)]
    return [rokoko.encode(60, 0.0, actors), rokoko.encode(60, 1 / 60, actors, lz4=True)]


def rokoko_garbage() -> dict[str, bytes]:
    good = json.loads(rokoko_valid()[0])

    def with_(change) -> bytes:
        doc = json.loads(json.dumps(good))
        change(doc)
        return json.dumps(doc).encode()

    return {
        "not json": b"{version: 3",
        "version 2": with_(lambda d: d.update(version=2)),
        "no fps": with_(lambda d: d.pop("fps")),
        "nan position": with_(lambda d: d["scene"]["actors"][0]["body"]["hip"]["position"].update(x="nan")),
        "no hip": with_(lambda d: d["scene"]["actors"][0]["body"].pop("hip")),
        "rotation not unit": with_(lambda d: d["scene"]["actors"][0]["body"]["hip"]["rotation"].update(w=9.0)),
        "bad lz4": rokoko.LZ4_MAGIC + b"\x40\x40garbage",
        # Python's JSON parser recurses once per bracket (found by the fuzz test, LZ4 inside); within a datagram
        "nested too deeply": b"[" * 60_000,
        "nested too deeply, lz4": lz4.frame.compress(b"[" * 60_000),
        "nameless actor": with_(lambda d: d["scene"]["actors"][0].pop("name")),
    }


def neuron_valid() -> list[bytes]:
    t = np.zeros((len(neuron.BONES), 3))
    t[0] = (0.0, 0.9, 0.0)
    t[1:] = (0.0, 0.1, 0.0)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(neuron.BONES), 1))
    return [neuron.encode(0, "Avatar", 1, t, q), neuron.encode(0, "Avatar", 2, t, q)]


def neuron_garbage() -> dict[str, bytes]:
    good = neuron_valid()[0]
    return {
        "short": good[:30],
        "bad token": b"\0\0" + good[2:],
        "count disagrees": good[:-4],
        "58 bones, not 59": neuron.encode(0, "A", 1, np.zeros((58, 3)), np.tile([0.0, 0, 0, 1], (58, 1))),
        "no displacement, no skeleton": neuron.encode(
            0, "A", 1, np.zeros((59, 3)), np.tile([0.0, 0, 0, 1], (59, 1)), False
        ),
        "nan": good[:-4] + struct.pack("<f", float("nan")),
    }


VALID = {"natnet": natnet_valid, "mvn": mvn_valid, "rokoko": rokoko_valid, "neuron": neuron_valid}
GARBAGE = {"natnet": natnet_garbage, "mvn": mvn_garbage, "rokoko": rokoko_garbage, "neuron": neuron_garbage}
