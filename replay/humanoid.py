"""The humanoid: Unity's HumanBodyBones and the mapped bones' local transforms (which joint stands
for which bone: :mod:`replay.bonemap`). Pure: no sockets, no wire format (VMC sends these bones:
:mod:`replay.wire.vmc`).

A recorded skeleton is sent as the humanoid bones its joints map to; a bone's local transform is
taken between the world transforms of its joint and of its parent bone's joint, so joints between
two mapped ones (CMU's ``LHipJoint``, ``Neck1``) fold into the child's transform and world
positions are exact. Rotations are relative to the skeleton's rest pose (the file's zero pose:
identity), which is what a receiver whose avatar was rigged in the same rest pose expects;
retargeting to an avatar with another rest pose is not done here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from replay.bonenames import HUMAN_BONES, HUMAN_PARENT, human_parent
from replay.kinematics import forward_kinematics, quat_conj, quat_mul, quat_rotate
from replay.skeleton import Motion

__all__ = [
    "HUMAN_BONES",
    "HUMAN_PARENT",
    "IDENTITY",
    "apply_root",
    "human_parent",
    "humanoid_transforms",
]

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
