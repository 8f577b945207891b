"""The motion data model: a skeleton and a motion on it, as arrays.

Shapes (T frames, J joints)::

    parents       (J,)        parent index, -1 for the root, parents[j] < j
    offsets       (J, 3)      rest offset of a joint from its parent, file units
    positions     (T, J, 3)   world joint positions, file units
    rotations     (T, J, 4)   local joint rotations, quaternions (x, y, z, w)
    translations  (T, J, 3)   local joint translations (the offset, or the
                              position channels where a joint has them)

End sites are joints (``end_site[j]`` is True) with an identity rotation, so
features can leave them out and drawings can keep them. The up axis is +Y, as
in BVH and ASF/AMC.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Motion", "Skeleton", "body_height", "body_root", "guess_unit", "UNITS"]

#: Length units seen in mocap files: label -> metres per unit. ``cmu`` is the
#: ASF ``:units length 0.45`` convention (inches / 0.45), also used by the
#: CMU BVH conversions.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "in": 0.0254,
    "cmu": 0.0254 / 0.45,
}

_TYPICAL_HEIGHT_M = 1.7


def _readonly(a: NDArray, dtype) -> NDArray:
    """A read-only view (no copy): the model's arrays cannot be written through."""
    a = np.asarray(a, dtype=dtype).view()
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class Skeleton:
    """Joint hierarchy in parents-before-children order.

    ``channels[j]`` is the joint's BVH channel layout (``"Xposition"``,
    ``"Zrotation"``, ...): the file's own for BVH, and for ASF skeletons the
    layout a BVH export uses. End sites have no channels.
    """

    names: tuple[str, ...]
    parents: NDArray[np.intp]
    offsets: NDArray[np.float64]
    channels: tuple[tuple[str, ...], ...]
    end_site: NDArray[np.bool_]

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "channels", tuple(tuple(c) for c in self.channels))
        object.__setattr__(self, "parents", _readonly(self.parents, np.intp))
        object.__setattr__(self, "offsets", _readonly(self.offsets, np.float64))
        object.__setattr__(self, "end_site", _readonly(self.end_site, np.bool_))
        j = len(self.names)
        if j == 0:
            raise ValueError("a skeleton needs at least one joint")
        if self.parents.shape != (j,) or self.offsets.shape != (j, 3) or self.end_site.shape != (j,):
            raise ValueError(f"parents, offsets and end_site must have {j} rows")
        if len(self.channels) != j:
            raise ValueError(f"channels must have {j} entries")
        if self.parents[0] != -1 or np.any(self.parents[1:] < 0) or np.any(self.parents[1:] >= np.arange(1, j)):
            raise ValueError("parents must list one root first and each parent before its children")
        if len(set(self.names)) != j:
            raise ValueError("joint names must be unique")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def children(self, j: int) -> NDArray[np.intp]:
        """Indices of the joints whose parent is ``j``, in order."""
        return np.flatnonzero(self.parents == j)

    def index(self, name: str) -> int:
        return self.names.index(name)


@dataclass(frozen=True, slots=True)
class Motion:
    """A skeleton moving: world positions and the local transforms behind them.

    ``unit`` names the length unit and ``metres_per_unit`` its size;
    ``unit_guessed`` is True when the file did not say (BVH never does) and it
    was guessed from the body height. ``height`` is :func:`body_height` in file
    units, computed when not given.
    """

    skeleton: Skeleton
    positions: NDArray[np.float64]
    rotations: NDArray[np.float64]
    translations: NDArray[np.float64]
    fps: float
    unit: str
    metres_per_unit: float
    unit_guessed: bool = False
    source: str = ""
    height: float = 0.0

    def __post_init__(self) -> None:
        for name, width in (("positions", 3), ("rotations", 4), ("translations", 3)):
            a = _readonly(getattr(self, name), np.float64)
            if a.ndim != 3 or a.shape[1:] != (self.skeleton.n_joints, width):
                raise ValueError(f"{name} must have shape (T, {self.skeleton.n_joints}, {width}), not {a.shape}")
            object.__setattr__(self, name, a)
        if not (self.positions.shape[0] == self.rotations.shape[0] == self.translations.shape[0]):
            raise ValueError("positions, rotations and translations must have the same number of frames")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be positive, not {self.fps}")
        if not (math.isfinite(self.metres_per_unit) and self.metres_per_unit > 0):
            raise ValueError(f"metres_per_unit must be positive, not {self.metres_per_unit}")
        if not self.height > 0 and self.positions.shape[0] > 0:
            object.__setattr__(self, "height", body_height(self.skeleton, self.positions, self.translations))

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return max(self.n_frames - 1, 0) / self.fps

    @property
    def times(self) -> NDArray[np.float64]:
        """Time of each frame in seconds, (T,)."""
        return np.arange(self.n_frames) / self.fps

    def frames(self, index) -> Motion:
        """The motion restricted to some frames (an index array or a slice)."""
        return Motion(
            self.skeleton,
            self.positions[index],
            self.rotations[index],
            self.translations[index],
            self.fps,
            self.unit,
            self.metres_per_unit,
            self.unit_guessed,
            self.source,
            self.height,
        )


def body_root(skeleton: Skeleton) -> int:
    """The first joint where the body branches (the pelvis).

    A root with a single child carries no pose of its own: Bandai's static
    ``joint_Root`` on the floor, a world or trajectory node in other rigs. This
    walks down such a chain to the first joint with more than one child.
    """
    j = 0
    while True:
        kids = skeleton.children(j)
        if len(kids) != 1:
            return j
        j = int(kids[0])


_HEAD = re.compile("head", re.IGNORECASE)
_FOOT = re.compile("foot|toe|ankle", re.IGNORECASE)


def _bone_lengths(translations: NDArray) -> NDArray:
    """Each joint's median bone length over the frames (J,) of ``translations`` (T, J, 3): the
    median of the norms, to the bit, where a joint whose translation never changes (a BVH joint
    without position channels: all but the root, most often) takes its first frame's norm."""
    if not len(translations):
        return np.median(np.linalg.norm(translations, axis=-1), axis=0)
    bone = np.linalg.norm(translations[0], axis=-1)
    moving = ~(translations == translations[:1]).all(axis=(0, 2))
    if moving.any():
        bone[moving] = np.median(np.linalg.norm(translations[:, moving], axis=-1), axis=0)
    return bone


def body_height(skeleton: Skeleton, positions: NDArray, translations: NDArray) -> float:
    """Standing height measured along the bones, in file units.

    Height = chain length from the pelvis (:func:`body_root`) to the head's
    leaf plus the chain length to the lowest foot leaf. Chain lengths are sums
    of bone lengths, so the measure does not change with the pose (a squat, a
    jump, arms raised) and scales with the file's unit. The head and the feet
    are found by name (``head``; ``foot``, ``toe``, ``ankle``), which every
    rig we know uses; without such names, the leaves highest and lowest above
    the pelvis in the median frame (+Y up) stand in. It overestimates stature
    a little (the hip's sideways offset, the foot's length) and misses the top
    of the head on rigs whose head end site has no length (Bandai).
    """
    parents = skeleton.parents
    n = len(parents)
    root = body_root(skeleton)
    bone = _bone_lengths(translations)  # (J,)
    chain = np.zeros(n)
    inside = np.zeros(n, dtype=bool)
    inside[root] = True
    head_side = np.zeros(n, dtype=bool)
    foot_side = np.zeros(n, dtype=bool)
    for j in range(root + 1, n):
        p = parents[j]
        if inside[p]:
            inside[j] = True
            chain[j] = chain[p] + bone[j]
            head_side[j] = head_side[p] or bool(_HEAD.search(skeleton.names[j]))
            foot_side[j] = foot_side[p] or bool(_FOOT.search(skeleton.names[j]))
    is_leaf = np.ones(n, dtype=bool)
    is_leaf[parents[parents >= 0]] = False
    leaves = is_leaf & inside
    if leaves.sum() < 2:
        return float(np.ptp(positions[..., 1], axis=1).max()) or 1.0
    heads = np.flatnonzero(leaves & head_side) if (leaves & head_side).any() else np.flatnonzero(leaves)
    feet = np.flatnonzero(leaves & foot_side) if (leaves & foot_side).any() else np.flatnonzero(leaves)
    rise = np.median(positions[:, heads, 1] - positions[:, root : root + 1, 1], axis=0)  # (heads,)
    head = heads[np.argmax(rise)]
    rise = np.median(positions[:, feet, 1] - positions[:, root : root + 1, 1], axis=0)  # (feet,)
    foot = feet[np.argmin(rise)]
    height = float(chain[head] + chain[foot])
    return height if height > 0 else 1.0


def guess_unit(height: float) -> str:
    """The unit in which ``height`` is closest to a typical adult's 1.7 m (in log scale)."""
    return min(UNITS, key=lambda u: abs(math.log(max(height, 1e-12) * UNITS[u] / _TYPICAL_HEIGHT_M)))
