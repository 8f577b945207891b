"""A skeleton's body read from its hierarchy alone: the pelvis where the body branches, its two
legs, its spine up to where the arms and the neck branch, each limb's chain of joints, and which
limb is on which side by a pose. Pure: parents and joint positions in, joint indices out; the
humanoid bone map (:mod:`replay.bonemap`) uses it for rigs whose names it cannot read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Body", "limb_bones", "sides_by_pose", "topology"]


@dataclass(frozen=True)
class Body:
    """A skeleton's body by its hierarchy (joint indices): ``hips``, the pelvis; ``spine`` from the
    pelvis's child up to the joint where the arms branch; ``neck`` from there to the head; ``limbs``
    the chains of joints from each limb's root to its end (its hand: where the fingers branch, or
    the last joint), legs first (the two that branch from the pelvis), then arms; ``fingers`` the
    joints branching from each limb's last joint."""

    hips: int
    spine: list[int]
    neck: list[int]
    limbs: list[list[int]]
    fingers: list[list[int]]


def topology(parents: NDArray, positions: NDArray | None = None, end_site: NDArray | None = None) -> Body | None:
    """The body by its hierarchy alone (``positions`` (J, 3), where given, tell the neck, the branch
    that rises, from the arms), or None when the skeleton does not branch like a body."""
    n = len(parents)
    end = np.zeros(n, dtype=bool) if end_site is None else np.asarray(end_site, dtype=bool)
    kids: list[list[int]] = [[] for _ in range(n)]
    for j in range(1, n):
        if parents[j] >= 0 and not end[j]:
            kids[int(parents[j])].append(j)
    size = np.ones(n, dtype=np.int64)
    for j in range(n - 1, 0, -1):  # parents come before children
        if parents[j] >= 0 and not end[j]:
            size[parents[j]] += size[j]
    big = [[c for c in kids[j] if size[c] >= 2] for j in range(n)]

    def chain(j: int, branch: list[list[int]] | None) -> list[int]:
        """From ``j`` down its largest child to the end, or to the first joint with two ``branch``es."""
        out = [j]
        while kids[j] and not (branch is not None and len(branch[j]) >= 2):
            j = max(kids[j], key=lambda c: size[c])
            out.append(j)
        return out

    hips = 0
    while len(big[hips]) == 1 and len(kids[hips]) == 1:  # a root or trajectory joint above the pelvis
        hips = big[hips][0]
    branches = sorted(big[hips], key=lambda c: -size[c])
    if len(branches) < 3:
        return None
    spine = chain(branches[0], big)  # up to where two big branches part (the arms)
    top = spine[-1]
    up = sorted(big[top], key=lambda c: -size[c])
    if len(up) < 3:
        return None
    ends = {c: chain(c, None)[-1] for c in up}
    if positions is None:  # the neck: the smallest of the three, or the one that goes most up
        neck_root = up[-1]
    else:
        axis = positions[top] - positions[hips]

        def rise(c: int) -> float:
            v = positions[ends[c]] - positions[top]
            return float(v @ axis) / (float(np.linalg.norm(v) * np.linalg.norm(axis)) or 1.0)

        neck_root = max(up, key=rise)
    arms = [c for c in up if c != neck_root][:2]
    neck = chain(neck_root, None)
    legs = [chain(c, None) for c in branches[1:3]]
    limbs = legs + [chain(a, kids) for a in arms]
    fingers = [kids[c[-1]] for c in limbs]
    return Body(hips, spine, neck, limbs, fingers)


def limb_bones(chain: list[int], at: NDArray | None, leg: bool, branched: bool) -> list[tuple[str, int]]:
    """A limb chain's bones: an arm that ends where its fingers branch (``branched``) ends at its
    hand; otherwise the chain's two longest consecutive segments, by joint positions ``at`` (J, 3),
    are the upper and lower limb."""
    names = ("UpperLeg", "LowerLeg", "Foot", "Toes") if leg else ("UpperArm", "LowerArm", "Hand")
    if len(chain) < 3:
        return []
    if not leg and branched:  # the chain stopped where the fingers branch: its last joint is the hand
        upper = len(chain) - 3
    elif at is None:  # a leg ends at its toes, an arm at its hand
        upper = max(len(chain) - (3 if not leg else 4), 0)
    else:
        seg = np.linalg.norm(np.diff(at[chain], axis=0), axis=1)  # joint i to joint i + 1
        pair = seg[:-1] + seg[1:]
        upper = int(np.argmax(pair)) if len(pair) else 0
    out = [(b, chain[upper + k]) for k, b in enumerate(names) if upper + k < len(chain)]
    if not leg and upper >= 1:
        out.insert(0, ("Shoulder", chain[upper - 1]))
    return out


def sides_by_pose(pair: list[list[int]], poses: list[NDArray], body: Body) -> list[str]:
    """Left and right for two limbs from joint positions (J, 3): the rest pose, then a frame's.
    In the first where the toes point clearly forward (their last segment more along the ground
    than down), the left is ``up x forward`` (right-handed axes, up from the pelvis to the head).
    Else the character's left is +X, as it is both in a Y-up rest pose facing +Z (BVH's) and a
    Z-up one facing -Y (Blender's), in the first pose where the limbs differ in X. Else in order."""
    hips, head, legs = body.hips, body.neck[-1], body.limbs[:2]

    def lateral(at: NDArray, left: NDArray) -> list[float]:
        return [float(at[c[min(1, len(c) - 1)]] @ left) for c in pair]

    for at in poses:
        up = at[head] - at[hips]
        up = up / (np.linalg.norm(up) or 1.0)
        t = np.sum([at[c[-1]] - at[c[-2]] for c in legs if len(c) >= 2], axis=0)
        forward = t - up * (t @ up)
        if np.linalg.norm(forward) > 0.5 * np.linalg.norm(t) > 0:
            a, b = lateral(at, np.cross(up, forward))
            return ["Left", "Right"] if a >= b else ["Right", "Left"]
    for at in poses:
        a, b = lateral(at, np.array([1.0, 0.0, 0.0]))
        if abs(a - b) > 1e-9 * (abs(a) + abs(b) + 1):
            return ["Left", "Right"] if a > b else ["Right", "Left"]
    return ["Left", "Right"]
