"""The VMC protocol (Virtual Motion Capture, OSC over UDP): the humanoid bones, a recorded skeleton's
joints mapped onto them, a motion's bones as VMC sends them, and a strict parser of VMC packets.

VMC (protocol.vmc.info) sends, usually as one OSC bundle per frame:

- ``/VMC/Ext/Root/Pos`` ``s`` name, ``f`` px py pz, qx qy qz qw (v2.1 adds scale and offset: 13 floats);
- ``/VMC/Ext/Bone/Pos`` ``s`` a Unity ``HumanBodyBones`` name, ``f`` px py pz, qx qy qz qw: the
  bone's LOCAL position and rotation (relative to its parent bone; the hips to the root);
- ``/VMC/Ext/OK`` ``i`` loaded (more ints in later versions) and ``/VMC/Ext/T`` ``f`` time.

Unity's coordinates are left-handed, Y up, metres. This project's are right-handed, Y up: a point
(x, y, z) is (-x, y, z) on the other side, and a rotation's quaternion (qx, qy, qz, qw) is
(qx, -qy, -qz, qw) (the mirror through the YZ plane; exact, so a round trip loses nothing).

A recorded skeleton is sent as the humanoid bones its joints map to (:data:`JOINT_NAMES`, which a
file can extend: :func:`load_bone_map`); a bone's local transform is taken between the world
transforms of its joint and of its parent bone's joint, so joints between two mapped ones (CMU's
``LHipJoint``, ``Neck1``) fold into the child's transform and world positions are exact. Rotations
are relative to the skeleton's rest pose (the file's zero pose: identity), which is what a
receiver whose avatar was rigged in the same rest pose expects; retargeting to an avatar with
another rest pose is not done here.

No sockets here: :mod:`replay.replayer` sends, :mod:`stream.sources.vmc` receives.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.kinematics import forward_kinematics, quat_conj, quat_mul, quat_rotate
from replay.limits import MAX_VALUE
from replay.protocol import ProtocolError
from replay.skeleton import Motion

__all__ = [
    "DEFAULT_PORT",
    "HUMAN_BONES",
    "HUMAN_PARENT",
    "IDENTITY",
    "JOINT_NAMES",
    "apply_root",
    "bone_map",
    "frame_bundle",
    "human_parent",
    "humanoid_transforms",
    "load_bone_map",
    "parse_packet",
    "unity_to_right_handed",
    "vmc_message",
]

#: Where VMC receivers listen (the protocol's default for a performer's data).
DEFAULT_PORT = 39539

_SIDES = ("Left", "Right")
_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Little")
_PHALANGES = ("Proximal", "Intermediate", "Distal")


def _tree() -> dict[str, str | None]:
    parent: dict[str, str | None] = {"Hips": None, "Spine": "Hips", "Chest": "Spine", "UpperChest": "Chest"}
    parent.update(Neck="UpperChest", Head="Neck", LeftEye="Head", RightEye="Head", Jaw="Head")
    for side in _SIDES:
        parent[f"{side}Shoulder"] = "UpperChest"
        parent[f"{side}UpperArm"] = f"{side}Shoulder"
        parent[f"{side}LowerArm"] = f"{side}UpperArm"
        parent[f"{side}Hand"] = f"{side}LowerArm"
        for finger in _FINGERS:
            up = f"{side}Hand"
            for phalanx in _PHALANGES:
                parent[f"{side}{finger}{phalanx}"] = up
                up = f"{side}{finger}{phalanx}"
    for side in _SIDES:
        parent[f"{side}UpperLeg"] = "Hips"
        parent[f"{side}LowerLeg"] = f"{side}UpperLeg"
        parent[f"{side}Foot"] = f"{side}LowerLeg"
        parent[f"{side}Toes"] = f"{side}Foot"
    return parent


#: Unity's HumanBodyBones (55) and each one's parent in the full humanoid tree; a rig without a
#: bone (UpperChest, the shoulders, toes, fingers are optional) hangs its children on the nearest
#: ancestor it has. Parents come before their children in this order.
HUMAN_PARENT: dict[str, str | None] = _tree()
HUMAN_BONES: tuple[str, ...] = tuple(HUMAN_PARENT)


def _joint_names() -> dict[str, tuple[str, ...]]:
    names: dict[str, tuple[str, ...]] = {
        "Hips": ("hips", "root"),
        "Spine": ("lowerback", "spine"),
        "Chest": ("upperback", "spine", "chest", "spine1"),
        "UpperChest": ("thorax", "spine1", "chest2", "spine2"),
        "Neck": ("lowerneck", "neck"),
        "Head": ("head",),
    }
    for side, s in (("Left", "l"), ("Right", "r")):
        low = side.lower()
        names[f"{side}Shoulder"] = (f"{s}clavicle", f"{low}collar", f"shoulder_{s}", f"{low}shoulder")
        names[f"{side}UpperArm"] = (f"{s}humerus", f"{low}arm", f"upperarm_{s}", f"{low}shoulder")
        names[f"{side}LowerArm"] = (f"{s}radius", f"{low}forearm", f"lowerarm_{s}", f"{low}elbow")
        names[f"{side}Hand"] = (f"{s}wrist", f"{low}hand", f"hand_{s}", f"{low}wrist")
        names[f"{side}UpperLeg"] = (f"{s}femur", f"{low}upleg", f"upperleg_{s}", f"{low}hip", f"{low}upperleg")
        names[f"{side}LowerLeg"] = (f"{s}tibia", f"{low}leg", f"lowerleg_{s}", f"{low}knee", f"{low}lowerleg")
        names[f"{side}Foot"] = (f"{s}foot", f"{low}foot", f"foot_{s}", f"{low}ankle")
        names[f"{side}Toes"] = (f"{s}toes", f"{low}toebase", f"{low}toe", f"toes_{s}", f"{low}toes")
    return names


#: For each humanoid bone, the joint names (lower case; a Mixamo ``mixamorig:`` prefix is ignored)
#: that stand for it in the common skeletons, in order of preference: CMU's BVH and ASF (and the
#: MotionBuilder export of the demo clip), LAFAN1 and Mixamo, Bandai Namco. Each joint stands for
#: at most one bone, so ``spine`` is CMU's chest (after ``lowerback``) and LAFAN1's spine.
JOINT_NAMES: dict[str, tuple[str, ...]] = _joint_names()


def load_bone_map(path: str | os.PathLike) -> dict[str, str]:
    """A JSON object ``{"joint name": "HumanBodyBone", ...}`` that names joints the table does
    not know (or overrides it); a :class:`MocapFormatError` says what is wrong."""
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as e:
        raise MocapFormatError(path, e.strerror or str(e)) from None
    except ValueError as e:
        raise MocapFormatError(path, f"not JSON: {e}") from None
    if not isinstance(doc, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in doc.items()):
        raise MocapFormatError(path, 'expected a JSON object {"joint name": "HumanBodyBone", ...}')
    unknown = [v for v in doc.values() if v not in HUMAN_PARENT]
    if unknown:
        raise MocapFormatError(path, f"{unknown[0]!r} is not a HumanBodyBones name")
    return doc


def bone_map(names: tuple[str, ...], parents: NDArray, extra: dict[str, str] | None = None) -> list[tuple[str, int]]:
    """(bone, joint) pairs, in :data:`HUMAN_BONES` order, for a skeleton's joint ``names`` and
    ``parents``: ``extra`` (joint name -> bone) first, then :data:`JOINT_NAMES`. The hips must be
    found, and each bone's joint must descend from its parent bone's (ValueError otherwise)."""
    key = [n.lower().removeprefix("mixamorig:") for n in names]
    used: set[int] = set()
    found: dict[str, int] = {}
    for joint, bone in (extra or {}).items():
        if joint in names:
            found[bone] = names.index(joint)
            used.add(found[bone])
    for bone in HUMAN_BONES:
        if bone in found:
            continue
        for candidate in JOINT_NAMES.get(bone, ()):
            j = next((j for j, k in enumerate(key) if k == candidate and j not in used), None)
            if j is not None:
                found[bone] = j
                used.add(j)
                break
    if "Hips" not in found:
        raise ValueError(f"no joint stands for the hips among {', '.join(names[:6])}, ...; name it in a bone map")

    def ancestors(j: int) -> set[int]:
        out = set()
        while j >= 0:
            out.add(j)
            j = int(parents[j])
        return out

    pairs = [(bone, found[bone]) for bone in HUMAN_BONES if bone in found]
    for bone, j in pairs[1:]:
        up = human_parent(bone, set(found))
        if up is not None and found[up] not in ancestors(j) - {j}:
            raise ValueError(f"{bone} is joint {names[j]!r}, which does not descend from {up}'s {names[found[up]]!r}")
    return pairs


def human_parent(bone: str, present: set[str]) -> str | None:
    """The nearest ancestor of ``bone`` among the ``present`` bones (None for the hips)."""
    up = HUMAN_PARENT[bone]
    while up is not None and up not in present:
        up = HUMAN_PARENT[up]
    return up


#: The rotation that turns nothing (scalar last).
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def apply_root(root_positions: NDArray, root_rotations: NDArray, positions: NDArray) -> NDArray:
    """Bone positions (n, B, 3) relative to the avatar's root, placed by the root's transforms
    (n, 3) and (n, 4): world positions (n, B, 3)."""
    return root_positions[:, None] + quat_rotate(root_rotations[:, None], positions)


def humanoid_transforms(motion: Motion, pairs: list[tuple[str, int]]) -> tuple[NDArray, NDArray]:
    """The mapped bones' local positions (T, B, 3), in metres, and rotations (T, B, 4), right-handed
    (scalar last): each relative to its parent bone's world transform (the hips: to the world)."""
    positions, world = forward_kinematics(motion.skeleton.parents, motion.translations, motion.rotations)
    positions = positions * motion.metres_per_unit
    present = {b for b, _ in pairs}
    joint = dict(pairs)
    local_pos = np.empty((motion.n_frames, len(pairs), 3))
    local_rot = np.empty((motion.n_frames, len(pairs), 4))
    for k, (bone, j) in enumerate(pairs):
        up = human_parent(bone, present)
        if up is None:
            local_pos[:, k], local_rot[:, k] = positions[:, j], world[:, j]
            continue
        p = joint[up]
        inverse = quat_conj(world[:, p])
        local_rot[:, k] = quat_mul(inverse, world[:, j])
        local_pos[:, k] = quat_rotate(inverse, positions[:, j] - positions[:, p])
    return local_pos, local_rot


def unity_to_right_handed(positions: NDArray, rotations: NDArray) -> tuple[NDArray, NDArray]:
    """Mirror through the YZ plane, either way: (..., 3) points and (..., 4) quaternions."""
    return positions * np.array([-1.0, 1.0, 1.0]), rotations * np.array([1.0, -1.0, -1.0, 1.0])


# -- encoding (python-osc builds the packets) -------------------------------------------------------


def frame_bundle(bones: tuple[str, ...], positions: NDArray, rotations: NDArray, time: float) -> bytes:
    """One frame as one OSC bundle (timetag "immediately"): the root at the origin, every bone's
    local transform (right-handed in, Unity's out), ``/VMC/Ext/OK 1`` and ``/VMC/Ext/T time``."""
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message_builder import OscMessageBuilder

    pos, rot = unity_to_right_handed(positions, rotations)
    bundle = OscBundleBuilder(IMMEDIATELY)

    def message(address: str, *args: tuple[str | int | float, str]) -> None:
        b = OscMessageBuilder(address)
        for value, tag in args:
            b.add_arg(value, tag)
        bundle.add_content(b.build())  # type: ignore[arg-type]

    message("/VMC/Ext/Root/Pos", ("root", "s"), *((v, "f") for v in (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)))
    for name, p, q in zip(bones, pos.tolist(), rot.tolist()):
        message("/VMC/Ext/Bone/Pos", (name, "s"), *((float(v), "f") for v in (*p, *q)))
    message("/VMC/Ext/OK", (1, "i"))
    message("/VMC/Ext/T", (float(time), "f"))
    return bundle.build().dgram


# -- decoding (strict, bounded: no python-osc in the receiving path) ----------------------------------

#: Nested bundles followed, and elements read, in one packet at most.
MAX_BUNDLE_DEPTH = 4
MAX_ELEMENTS = 1024


def _string(data: bytes, at: int) -> tuple[str, int]:
    end = data.find(b"\0", at)
    if end < 0:
        raise ProtocolError("OSC string without its NUL")
    try:
        text = data[at:end].decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("OSC string is not UTF-8") from None
    return text, (end + 4) & ~3


def _message(data: bytes) -> tuple[str, list[object]]:
    address, at = _string(data, 0)
    if not address.startswith("/"):
        raise ProtocolError(f"not an OSC message: address {address[:40]!r}")
    if at >= len(data):
        return address, []  # an old-style message without type tags: no arguments
    tags, at = _string(data, at)
    if not tags.startswith(","):
        raise ProtocolError(f"{address[:60]}: type tags {tags[:20]!r} do not start with ','")
    numeric = tags[2:] if tags[1:2] == "s" else ""
    if numeric and numeric.strip("fi") == "":  # a name and numbers, VMC's usual shape: one unpack for the numbers
        name, at = _string(data, at)
        if at + 4 * len(numeric) > len(data):
            raise ProtocolError(f"{address[:60]}: arguments end early")
        return address, [name, *struct.unpack_from(">" + numeric, data, at)]
    args: list[object] = []
    for tag in tags[1:]:
        if tag in "fi":
            if at + 4 > len(data):
                raise ProtocolError(f"{address[:60]}: arguments end early")
            args.append(struct.unpack_from(">f" if tag == "f" else ">i", data, at)[0])
            at += 4
        elif tag == "d":
            if at + 8 > len(data):
                raise ProtocolError(f"{address[:60]}: arguments end early")
            args.append(struct.unpack_from(">d", data, at)[0])
            at += 8
        elif tag == "s":
            text, at = _string(data, at)
            args.append(text)
        elif tag in "TF":
            args.append(tag == "T")
        else:
            raise ProtocolError(f"{address[:60]}: unsupported OSC type tag {tag!r}")
    return address, args


def parse_packet(data: bytes, depth: int = 0) -> Iterator[tuple[str, list[object]]]:
    """The (address, arguments) of every message in an OSC packet, bundles unpacked in order
    (their timetags ignored: a frame is handled when it arrives). ProtocolError names the problem."""
    data = bytes(data)
    if not data.startswith(b"#bundle\0"):
        yield _message(data)
        return
    if depth >= MAX_BUNDLE_DEPTH:
        raise ProtocolError(f"OSC bundles nested deeper than {MAX_BUNDLE_DEPTH}")
    at, count = 16, 0
    while at < len(data):
        if at + 4 > len(data):
            raise ProtocolError("OSC bundle element without its size")
        (size,) = struct.unpack_from(">i", data, at)
        if size <= 0 or size % 4 or at + 4 + size > len(data):
            raise ProtocolError(f"OSC bundle element of {size} bytes does not fit the packet")
        count += 1
        if count > MAX_ELEMENTS:
            raise ProtocolError(f"OSC bundle with more than {MAX_ELEMENTS} elements")
        yield from parse_packet(data[at + 4 : at + 4 + size], depth + 1)
        at += 4 + size


def _transform(address: str, args: list[object]) -> tuple[float, ...]:
    """px py pz qx qy qz qw as plain floats, checked, the quaternion normalised (Python floats:
    numpy's per-call cost would dominate seven numbers)."""
    values = args[1:8]
    if not all(type(v) is float or type(v) is int for v in values):
        raise ProtocolError(f"{address}: expected a name and 7 numbers")
    v = [float(x) for x in values]  # type: ignore[arg-type]
    if not all(math.isfinite(x) and -MAX_VALUE <= x <= MAX_VALUE for x in v):
        raise ProtocolError(f"{address}: numbers must be finite and within +-{MAX_VALUE:g}")
    norm = math.sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6])
    if not 0.5 <= norm <= 2.0:  # a unit quaternion, give or take float32 rounding and sloppy senders
        raise ProtocolError(f"{address}: rotation of norm {norm:.3g} is not a unit quaternion")
    return (v[0], v[1], v[2], v[3] / norm, v[4] / norm, v[5] / norm, v[6] / norm)


def vmc_message(address: str, args: list[object]) -> tuple:
    """What one VMC message says: ``("bone", name, transform)`` and ``("root", transform)``, a
    transform being (px, py, pz, qx, qy, qz, qw) in Unity's coordinates, as sent, ``("ok",)``, ``("time", t)``,
    or ``("other", address)`` for VMC messages that carry no motion (blend shapes, cameras,
    devices, ...). ProtocolError for anything malformed or not VMC."""
    if address == "/VMC/Ext/Bone/Pos":
        if len(args) != 8 or type(args[0]) is not str:
            raise ProtocolError(f"{address}: expected a bone name and 7 numbers, got {len(args)} arguments")
        if args[0] not in HUMAN_PARENT:
            raise ProtocolError(f"{address}: {args[0][:40]!r} is not a HumanBodyBones name")
        return ("bone", args[0], _transform(address, args))
    if address == "/VMC/Ext/Root/Pos":
        if len(args) not in (8, 14) or type(args[0]) is not str:
            raise ProtocolError(f"{address}: expected a name and 7 (or 13) numbers, got {len(args)} arguments")
        return ("root", _transform(address, args))
    if address == "/VMC/Ext/OK":
        return ("ok",)
    if address == "/VMC/Ext/T":
        if len(args) != 1 or type(args[0]) is not float or not np.isfinite(args[0]):
            raise ProtocolError(f"{address}: expected one finite float")
        return ("time", float(args[0]))
    if address.startswith("/VMC/"):
        return ("other", address)
    raise ProtocolError(f"not a VMC message: {address[:60]!r}")
