"""The humanoid: Unity's HumanBodyBones, a recorded skeleton's joints mapped onto them, and the
mapped bones' local transforms. Pure: no sockets, no wire format (VMC sends these bones:
:mod:`replay.wire.vmc`).

A recorded skeleton is sent as the humanoid bones its joints map to (:data:`JOINT_NAMES`, which a
file can extend: :func:`load_bone_map`); a bone's local transform is taken between the world
transforms of its joint and of its parent bone's joint, so joints between two mapped ones (CMU's
``LHipJoint``, ``Neck1``) fold into the child's transform and world positions are exact. Rotations
are relative to the skeleton's rest pose (the file's zero pose: identity), which is what a
receiver whose avatar was rigged in the same rest pose expects; retargeting to an avatar with
another rest pose is not done here.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.kinematics import forward_kinematics, quat_conj, quat_mul, quat_rotate
from replay.skeleton import Motion

__all__ = [
    "HUMAN_BONES",
    "HUMAN_PARENT",
    "IDENTITY",
    "JOINT_NAMES",
    "apply_root",
    "bone_map",
    "human_parent",
    "humanoid_transforms",
    "load_bone_map",
]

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
