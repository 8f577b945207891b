"""Perception Neuron's BVH broadcast (Axis Neuron, and Axis Studio's "BVH" output), binary form, over
UDP (Axis Neuron's default port 7002): decoded and built. Pure: :mod:`stream.sources.neuron`
receives, :mod:`replay.playback.studio` sends a file as Axis would.

As the Axis Neuron user manual lays out the binary BVH data (its "BVH data header" structure), a
datagram is a 64-byte header, little-endian: ``uint16`` token 0xDDFF, the data version (4 bytes:
build, revision, minor, major), ``uint16`` the number of floats that follow, ``uint8`` with
displacement, ``uint8`` with reference, ``uint32`` the avatar index, the avatar name (32 bytes),
``uint32`` the frame index, three reserved ``uint32``, ``uint16`` token 0xEEFF; then the floats.
With reference, the first 6 are the reference bone's. Then per bone in the hierarchy's order:
with displacement, X Y Z position and Y X Z rotation (6 floats); without, the root's 6 and 3
rotations for each other bone. Positions are in centimetres, rotations in degrees (BVH's
``Yrotation Xrotation Zrotation``), Y up, right-handed.

The hierarchy is not in the datagram: it is Axis Neuron's standard 59 bones (:data:`BONES`) unless
the user exports the actor's BVH from the app and gives it.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from replay.kinematics import euler_to_quat, quat_to_euler
from replay.wire.binary import widen
from replay.wire.messages import ProtocolError

__all__ = [
    "BONES",
    "DEFAULT_PORT",
    "HEADER",
    "PARENT",
    "NeuronFrame",
    "decode",
    "encode",
    "encode_values",
    "floats_for",
    "frame_values",
]

DEFAULT_PORT = 7002
HEADER = struct.Struct("<H4BHBBI32sIIIIH")
TOKEN1, TOKEN2 = 0xDDFF, 0xEEFF
#: Floats in one datagram at most (a hierarchy of 256 bones with displacement and a reference).
MAX_FLOATS = 6 * 257


def _tree() -> dict[str, str | None]:
    parent: dict[str, str | None] = {"Hips": None}
    for side in ("Right", "Left"):
        parent |= {f"{side}UpLeg": "Hips", f"{side}Leg": f"{side}UpLeg", f"{side}Foot": f"{side}Leg"}
    parent |= {
        "Spine": "Hips",
        "Spine1": "Spine",
        "Spine2": "Spine1",
        "Spine3": "Spine2",
        "Neck": "Spine3",
        "Head": "Neck",
    }
    for side in ("Right", "Left"):
        parent |= {f"{side}Shoulder": "Spine3", f"{side}Arm": f"{side}Shoulder", f"{side}ForeArm": f"{side}Arm"}
        parent[f"{side}Hand"] = f"{side}ForeArm"
        parent |= {f"{side}HandThumb1": f"{side}Hand", f"{side}HandThumb2": f"{side}HandThumb1"}
        parent[f"{side}HandThumb3"] = f"{side}HandThumb2"
        for finger in ("Index", "Middle", "Ring", "Pinky"):
            parent[f"{side}InHand{finger}"] = f"{side}Hand"
            parent[f"{side}Hand{finger}1"] = f"{side}InHand{finger}"
            parent[f"{side}Hand{finger}2"] = f"{side}Hand{finger}1"
            parent[f"{side}Hand{finger}3"] = f"{side}Hand{finger}2"
    return parent


#: Axis Neuron's standard hierarchy (59 bones) and each bone's parent, in its BVH's order.
PARENT: dict[str, str | None] = _tree()
BONES: tuple[str, ...] = tuple(PARENT)


class NeuronFrame(NamedTuple):
    avatar: int
    name: str
    frame: int
    displacement: bool
    translations: NDArray | None  # (J, 3) metres, with displacement (the root's alone without: (1, 3))
    rotations: NDArray  # (J, 4) local x y z w


def floats_for(bones: int, displacement: bool, reference: bool) -> int:
    """How many floats a frame of ``bones`` bones has."""
    return (6 * bones if displacement else 6 + 3 * (bones - 1)) + (6 if reference else 0)


def decode(data: bytes, bones: int | None = None) -> NeuronFrame:
    """One datagram, for a hierarchy of ``bones`` bones (default: as many as the data holds with
    displacement, else the standard 59); ProtocolError for anything malformed."""
    if len(data) < HEADER.size:
        raise ProtocolError(f"Axis Neuron: a datagram of {len(data)} bytes, shorter than the {HEADER.size}-byte header")
    t1, _b, _r, _mi, _ma, count, disp, ref, avatar, name, frame, _x, _y, _z, t2 = HEADER.unpack_from(data)
    if t1 != TOKEN1 or t2 != TOKEN2:
        raise ProtocolError(
            f"Axis Neuron: tokens {t1:#06x} and {t2:#06x}, expected 0xddff and 0xeeff (binary BVH data)"
        )
    if disp > 1 or ref > 1:
        raise ProtocolError(f"Axis Neuron: displacement {disp} and reference {ref} must be 0 or 1")
    if not 6 <= count <= MAX_FLOATS or len(data) != HEADER.size + 4 * count:
        raise ProtocolError(f"Axis Neuron: the header says {count} floats, {(len(data) - HEADER.size) / 4:g} came")
    values = widen(np.frombuffer(data, dtype="<f4", count=count, offset=HEADER.size))
    if not np.isfinite(values).all() or np.abs(values).max() > 1e7:
        raise ProtocolError("Axis Neuron: values must be finite")
    if ref:
        values = values[6:]
    if bones is None:
        bones = len(values) // 6 if disp else len(BONES)
    if len(values) != floats_for(bones, bool(disp), False):
        want, what = floats_for(bones, bool(disp), False), "with" if disp else "without"
        raise ProtocolError(f"Axis Neuron: {len(values)} floats, not the {want} of {bones} bones {what} displacement")
    if disp:
        six = values.reshape(bones, 6)
        translations, angles = six[:, :3] / 100.0, six[:, 3:]
    else:
        translations = values[None, :3] / 100.0
        angles = np.concatenate([values[3:6], values[6:]]).reshape(bones, 3)
    rotations = euler_to_quat(angles, "YXZ")
    label = name.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    return NeuronFrame(avatar, label, frame, bool(disp), translations, rotations)


def frame_values(translations: NDArray, rotations: NDArray, displacement: bool = True) -> NDArray:
    """The floats of frames (..., count): local ``translations`` (..., J, 3) metres and ``rotations``
    (..., J, 4) x y z w as centimetres and Y X Z degrees (without displacement: the root's
    translation alone)."""
    q = np.asarray(rotations, dtype=np.float64)
    angles = quat_to_euler(q.reshape(-1, 4), "YXZ").reshape(q.shape[:-1] + (3,))
    t = np.asarray(translations, dtype=np.float64) * 100.0
    lead = t.shape[:-2]
    if displacement:
        return np.concatenate([t, angles], axis=-1).reshape(lead + (-1,))
    return np.concatenate([t[..., 0, :], angles.reshape(lead + (-1,))], axis=-1)


def encode_values(avatar: int, name: str, frame: int, values: NDArray, displacement: bool = True) -> bytes:
    """A datagram of one frame's floats (:func:`frame_values`)."""
    label = name.encode()[:31].ljust(32, b"\0")
    n = len(values)
    head = HEADER.pack(TOKEN1, 0, 0, 0, 1, n, int(displacement), 0, avatar, label, frame & 0xFFFFFFFF, 0, 0, 0, TOKEN2)
    return head + np.asarray(values, dtype="<f4").tobytes()


def encode(
    avatar: int, name: str, frame: int, translations: NDArray, rotations: NDArray, displacement: bool = True
) -> bytes:
    """A datagram: local ``translations`` (J, 3) metres and ``rotations`` (J, 4) x y z w of a
    hierarchy's bones (without displacement only the root's translation goes)."""
    return encode_values(avatar, name, frame, frame_values(translations, rotations, displacement), displacement)
