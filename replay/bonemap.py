"""Which joint of a recorded skeleton stands for which humanoid bone (Unity's HumanBodyBones,
:mod:`replay.humanoid`). Pure: names, parents and a pose in, (bone, joint) pairs out.

Three passes, each only for the bones the ones before left:

1. the names a user gives (a bone map file, :func:`load_bone_map`);
2. the joint names of the common rigs (:data:`JOINT_NAMES`: CMU's BVH and ASF, the MotionBuilder
   export of the demo clip, LaFAN1, Mixamo, Bandai Namco), then the same words in any of the
   usual spellings: a side as a prefix or suffix (``l``/``r``, ``L_``/``R_``, ``Left``/``Right``,
   ``.L``/``.R``, ``_l``/``_r``), a namespace (``mixamorig:``, ``Skeleton1_``) or a ``Joint`` word
   around it, and the anatomical words (hip, knee, ankle, shoulder, elbow, wrist; thigh, shin;
   Motive's ``Ab``, ``UArm``, ``FArm``; Xsens MVN's vertebrae ``L5``, ``L3``, ``T8``): :data:`WORDS`;
3. the hierarchy itself (:func:`replay.body.topology`): the pelvis where the body branches, its two legs and
   its spine up to where the arms and the neck branch (the neck: the branch that rises), each
   limb's bones by where its fingers branch or by its longest segments, the sides from the names
   along the chain or, without them, from a pose (the toes point forward, the head up).

:func:`map_skeleton` also says which of the body's :data:`CORE_BONES` no joint stands for, so
that a sender can say so instead of sending a body without legs.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from replay.body import limb_bones, sides_by_pose, topology
from replay.bonenames import JOINT_NAMES, WORDS, by_names, read_name
from replay.errors import MocapFormatError
from replay.formats.reading import decode_text
from replay.humanoid import HUMAN_BONES, HUMAN_PARENT, human_parent
from replay.kinematics import IDENTITY_QUAT, forward_kinematics
from replay.skeleton import Skeleton

__all__ = [
    "CORE_BONES",
    "JOINT_NAMES",
    "WORDS",
    "BoneMap",
    "bone_map",
    "load_bone_map",
    "map_skeleton",
    "read_name",
]

_SIDES = ("Left", "Right")


#: The bones without which a humanoid body is not whole (a sender says which are missing).
CORE_BONES: tuple[str, ...] = (
    "Hips",
    "Spine",
    "Head",
    *(f"{s}{b}" for s in _SIDES for b in ("UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot")),
)


@dataclass(frozen=True)
class BoneMap:
    """``pairs``: (bone, joint) in :data:`~replay.humanoid.HUMAN_BONES` order; ``missing``: the
    :data:`CORE_BONES` no joint stands for; ``guessed_sides``: left and right were told apart by
    a pose, not by names."""

    pairs: list[tuple[str, int]]
    missing: tuple[str, ...]
    guessed_sides: bool = False

    @property
    def bones(self) -> tuple[str, ...]:
        return tuple(b for b, _ in self.pairs)


def load_bone_map(path: str | os.PathLike) -> dict[str, str]:
    """A JSON object ``{"joint name": "HumanBodyBone", ...}`` that names joints the table does
    not know (or overrides it); a :class:`MocapFormatError` says what is wrong."""
    try:
        doc = json.loads(decode_text(Path(path).read_bytes()))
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


def map_skeleton(skeleton: Skeleton, extra: dict[str, str] | None = None, pose: NDArray | None = None) -> BoneMap:
    """The humanoid bones of ``skeleton``'s joints, by the three passes of the module docstring;
    ``pose`` (J, 3), a frame's joint positions, places the body for the hierarchy's pass (which
    way is up, forward and left) where the rest pose would not (rigs whose zero pose has every bone
    along one axis)."""
    identity = np.broadcast_to(IDENTITY_QUAT, (1, skeleton.n_joints, 4))
    rest = forward_kinematics(skeleton.parents, skeleton.offsets[None], identity)[0][0]  # (J, 3), the zero pose
    at = rest if pose is None else np.asarray(pose, dtype=np.float64)
    return _map(skeleton.names, skeleton.parents, extra, at, skeleton.end_site, rest)


def bone_map(
    names: tuple[str, ...],
    parents: NDArray,
    extra: dict[str, str] | None = None,
    positions: NDArray | None = None,
    end_site: NDArray | None = None,
) -> list[tuple[str, int]]:
    """(bone, joint) pairs, in :data:`HUMAN_BONES` order, for a skeleton's joint ``names`` and
    ``parents`` (and, where known, its joints' ``positions`` (J, 3) in a pose and its ``end_site``
    (J,) flags, which the hierarchy's pass uses): ``extra`` (joint name -> bone) first. The hips
    must be found, and each bone's joint must descend from its parent bone's (ValueError otherwise)."""
    return _map(names, parents, extra, positions, end_site).pairs


def _map(names, parents, extra, positions, end_site, rest=None) -> BoneMap:
    parents = np.asarray(parents)
    if end_site is None:
        end_site = np.array([n.lower().endswith("_end") for n in names], dtype=bool)
    found: dict[str, int] = {}
    for joint, bone in (extra or {}).items():
        if joint in names:
            found[bone] = names.index(joint)
    given = set(found)
    by_names(names, found)
    guessed = False
    if not _whole(found):
        guessed = _by_topology(names, parents, positions, end_site, found, given, rest)
    if "Hips" not in found:
        raise ValueError(f"no joint stands for the hips among {', '.join(names[:6])}, ...; name it in a bone map")
    for bone in HUMAN_BONES[1:]:  # parents first: a bone dropped here is absent for its children
        if bone not in found:
            continue
        j = found[bone]
        up = human_parent(bone, set(found))
        if up is not None and found[up] not in _ancestors(parents, j) - {j}:
            if bone in given:
                raise ValueError(
                    f"{bone} is joint {names[j]!r}, which does not descend from {up}'s {names[found[up]]!r}"
                )
            del found[bone]  # a name read wrong: the bone is left out (and said missing if it is a core one)
    pairs = [(bone, found[bone]) for bone in HUMAN_BONES if bone in found]
    missing = tuple(b for b in CORE_BONES if b not in found)
    return BoneMap(pairs, missing, guessed and any(b.startswith(_SIDES) for b in found))


def _whole(found: dict[str, int]) -> bool:
    return all(b in found for b in CORE_BONES)


def _ancestors(parents: NDArray, j: int) -> set[int]:
    out = set()
    while j >= 0:
        out.add(j)
        j = int(parents[j])
    return out


def _side_of(names: tuple[str, ...], chain: list[int]) -> str | None:
    sides = [s for s, _ in (read_name(names[j]) for j in chain) if s is not None]
    return max(set(sides), key=sides.count) if sides else None


def _by_topology(names, parents, positions, end_site, found: dict[str, int], given: set[str], rest=None) -> bool:
    """Fill the bones the names left from :func:`replay.body.topology`; True if a side was told by the pose.
    Where the names found no spine, the hierarchy's spine replaces the trunk the names found
    (SMPL's ``Spine1`` is its lowest spine joint, CMU's its chest)."""
    body = topology(parents, positions, end_site)
    if body is None:
        return False
    if "Spine" not in found:
        for bone in ("Chest", "UpperChest"):
            if bone in found and bone not in given and found[bone] in body.spine:
                del found[bone]
    at = None if positions is None else np.asarray(positions, dtype=np.float64)
    poses = [p for p in (rest, at) if p is not None]
    if len(poses) == 2 and poses[1] is poses[0]:  # no frame given: the rest pose is the one pose
        poses = poses[:1]
    trunk: list[tuple[str, int]] = [("Hips", body.hips)]
    spine = body.spine
    trunk.append(("Spine", spine[0]))
    if len(spine) >= 2:
        trunk.append(("Chest", spine[len(spine) // 2] if len(spine) >= 4 else spine[1]))
    if len(spine) >= 3:
        trunk.append(("UpperChest", spine[-1]))
    neck = body.neck
    trunk += [("Head", neck[-1])] if len(neck) == 1 else [("Neck", neck[0]), ("Head", neck[-1])]
    guessed = False
    limbs = body.limbs
    sides: list[list[str]] = []
    for pair in (limbs[:2], limbs[2:]):
        first, second = (_side_of(names, c) for c in pair)
        if first and second and first != second:
            sides.append([first, second])
        elif first or second:
            one = first or _other(str(second))
            sides.append([one, _other(one)])
        else:
            sides.append(sides_by_pose(pair, poses, body))
            guessed = True
    proposals = list(trunk)
    for k, chain in enumerate(limbs):
        side = sides[k // 2][k % 2]
        branched = len(body.fingers[k]) >= 2
        proposals += [(side + b, j) for b, j in limb_bones(chain, at, k < 2, branched)]
    used = set(found.values())
    for bone, j in proposals:
        if bone not in found and j not in used:
            found[bone] = j
            used.add(j)
    return guessed


def _other(side: str) -> str:
    return "Right" if side == "Left" else "Left"
