"""glTF 2.0: a motion, keyed at chosen frames, as a node hierarchy and one animation.

glTF is small enough to write with numpy and the json module (no library needed: the document is
JSON, the data one little-endian buffer). What is written:

- one node per joint (its name, its rest offset as ``translation``, in metres, Y up: the project's
  own convention is glTF's), children in the skeleton's order, one scene holding the root;
- a visible figure without a skin: for every bone (joint with a parent) a node under the parent
  joint, turned to point at the child and scaled to the bone's length, holding one shared
  octahedron mesh; so the bones move with their parents and any plain viewer shows the figure;
- one animation: for every joint a rotation channel (its local rotations as unit quaternions,
  sign-continuous from key to key), and for the root and every joint with translation channels a
  translation channel, all sampled at the key frames only, at their times in seconds, ``LINEAR``
  (spherical for rotations). Played back, this is exactly the rotation-space reconstruction ``kfm
  evaluate`` reports as ``mpjpe_rot``.

``.glb`` is the binary container (JSON chunk and BIN chunk); ``.gltf`` embeds the buffer as a
base64 ``data:`` URI, one file either way. Files are written to a temporary name and renamed, so a
failure leaves no partial file.
"""

from __future__ import annotations

import base64
import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Motion

__all__ = ["write_gltf"]

_FLOAT, _USHORT = 5126, 5123
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
#: An octahedron along +Y from 0 to 1, a tenth as wide: the bone shape.
_BONE_VERTICES = np.array(
    [[0, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0.1], [-0.1, 0.1, 0], [0, 0.1, -0.1], [0, 1, 0]], dtype=np.float32
)
_BONE_TRIANGLES = np.array(
    [[0, 2, 1], [0, 3, 2], [0, 4, 3], [0, 1, 4], [5, 1, 2], [5, 2, 3], [5, 3, 4], [5, 4, 1]], dtype=np.uint16
)


def _turn_to(direction: NDArray) -> NDArray:
    """The unit quaternion (x, y, z, w) turning +Y onto ``direction`` (3,)."""
    d = direction / np.linalg.norm(direction)
    y = np.array([0.0, 1.0, 0.0])
    c = float(y @ d)
    if c < -1 + 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])  # half a turn about X
    axis = np.cross(y, d)
    q = np.array([*axis, 1.0 + c])
    return q / np.linalg.norm(q)


def _continuous(q: NDArray) -> NDArray:
    """Quaternions (k, 4), normalised, each on the same side as the one before (q and -q are one
    rotation; the shorter arc is then the one interpolated)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if len(q) > 1:
        flip = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
        sign = np.where(np.logical_xor.accumulate(flip), -1.0, 1.0)
        q = q.copy()
        q[1:] *= sign[:, None]
    return q


class _Buffer:
    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: NDArray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        while len(self.data) % 4:
            self.data += b"\0"
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": array.nbytes}
        if target is not None:
            view["target"] = target
        self.data += array.tobytes()
        self.views.append(view)
        accessor: dict[str, Any] = {
            "bufferView": len(self.views) - 1,
            "componentType": _USHORT if array.dtype == np.uint16 else _FLOAT,
            "count": int(array.shape[0]) if kind != "SCALAR" or array.ndim == 1 else int(array.size),
            "type": kind,
        }
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            accessor["min"] = [float(v) for v in flat.min(axis=0)]
            accessor["max"] = [float(v) for v in flat.max(axis=0)]
            if array.dtype == np.uint16:
                accessor["min"], accessor["max"] = [int(v) for v in accessor["min"]], [int(v) for v in accessor["max"]]
        self.accessors.append(accessor)
        return len(self.accessors) - 1


def gltf_document(motion: Motion, keys: NDArray) -> tuple[dict, bytes]:
    """The glTF JSON and its binary buffer for ``motion`` keyed at frames ``keys`` (sorted, distinct)."""
    s = motion.skeleton
    keys = np.asarray(keys, dtype=np.intp)
    scale = motion.metres_per_unit
    buf = _Buffer()
    nodes: list[dict] = []
    for j, name in enumerate(s.names):
        nodes.append({"name": name, "translation": [float(v) * scale for v in s.offsets[j]]})
    children: list[list[int]] = [[] for _ in s.names]
    for j, p in enumerate(s.parents[1:], 1):
        children[int(p)].append(j)
    # the bone shape, shared by one node per bone
    mesh_nodes: list[tuple[int, int]] = []
    positions = buf.add(_BONE_VERTICES, "VEC3", _ARRAY_BUFFER, bounds=True)
    indices = buf.add(_BONE_TRIANGLES.reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER, bounds=True)
    for j, p in enumerate(s.parents[1:], 1):
        offset = s.offsets[j] * scale
        length = float(np.linalg.norm(offset))
        if length <= 0:
            continue
        q = _turn_to(offset)
        nodes.append(
            {"name": f"{s.names[j]}_bone", "mesh": 0, "rotation": [float(v) for v in q], "scale": [length] * 3}
        )
        mesh_nodes.append((int(p), len(nodes) - 1))
    for p, k in mesh_nodes:
        children[p].append(k)
    for j, c in enumerate(children):
        if c:
            nodes[j]["children"] = c
    # the animation: key times, then per joint its rotation and, where it moves, its translation
    times = buf.add((keys / motion.fps).astype(np.float32), "SCALAR", bounds=True)
    samplers: list[dict] = []
    channels: list[dict] = []
    moving = [j == 0 or any(c.endswith("position") for c in s.channels[j]) for j in range(s.n_joints)]
    for j in range(s.n_joints):
        if s.end_site[j]:
            continue
        rotation = _continuous(motion.rotations[keys, j].astype(np.float64)).astype(np.float32)
        samplers.append({"input": times, "output": buf.add(rotation, "VEC4"), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": j, "path": "rotation"}})
        if moving[j]:
            translation = (motion.translations[keys, j] * scale).astype(np.float32)
            samplers.append({"input": times, "output": buf.add(translation, "VEC3"), "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": j, "path": "translation"}})
    doc = {
        "asset": {"version": "2.0", "generator": "keyframe-mocap (kfm export)"},
        "scene": 0,
        "scenes": [{"name": Path(motion.source).stem or "motion", "nodes": [0]}],
        "nodes": nodes,
        "meshes": [{"name": "bone", "primitives": [{"attributes": {"POSITION": positions}, "indices": indices}]}],
        "animations": [
            {"name": "keys" if len(keys) < motion.n_frames else "motion", "samplers": samplers, "channels": channels}
        ],
        "buffers": [{"byteLength": len(buf.data)}],
        "bufferViews": buf.views,
        "accessors": buf.accessors,
    }
    return doc, bytes(buf.data)


def _glb(doc: dict, data: bytes) -> bytes:
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    data += b"\0" * (-len(data) % 4)
    total = 12 + 8 + len(text) + 8 + len(data)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<I4s", len(text), b"JSON")
        + text
        + struct.pack("<I4s", len(data), b"BIN\0")
        + data
    )


def write_gltf(path: str | os.PathLike, motion: Motion, keys: NDArray) -> int:
    """Write ``motion`` keyed at ``keys`` to ``path`` (``.glb`` or ``.gltf``); returns its size in
    bytes. Written to a temporary file beside it and renamed: no partial file on failure."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".gltf"):
        raise ValueError(f"{path}: the output must end in .glb or .gltf")
    doc, data = gltf_document(motion, keys)
    if suffix == ".glb":
        blob = _glb(doc, data)
    else:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(data).decode()
        blob = json.dumps(doc, indent=1).encode()
    temporary = path.with_name(f".{path.name}.partial")
    try:
        temporary.write_bytes(blob)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    return len(blob)
