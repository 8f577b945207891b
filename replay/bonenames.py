"""The names of the humanoid's bones and of the joints that stand for them: Unity's HumanBodyBones
tree, the common rigs' joint names and the words joint names are made of. The standard library
only (``re``), so that Blender's own Python reads the same names as :mod:`replay.bonemap` (the
live-link add-on ships this module); the hierarchy's pass, which needs numpy, is in
:mod:`replay.bonemap` and :mod:`replay.body`."""

from __future__ import annotations

import re

__all__ = ["HUMAN_BONES", "HUMAN_PARENT", "JOINT_NAMES", "WORDS", "by_names", "human_parent", "read_name"]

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


def human_parent(bone: str, present: set[str]) -> str | None:
    """The nearest ancestor of ``bone`` among the ``present`` bones (None for the hips)."""
    up = HUMAN_PARENT[bone]
    while up is not None and up not in present:
        up = HUMAN_PARENT[up]
    return up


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

#: The words a joint's name is made of (side and namespace taken off, lower case, no separators)
#: and the bone each names: a limb's word with a side (``Left`` or ``Right`` put before it), a
#: trunk's without. ``shoulder`` is the collar bone where the same side has an upper arm of its
#: own, else the upper arm (``lShoulder``, ``lElbow``, ``lWrist``); ``hip`` with a side is the
#: thigh, without one the pelvis.
WORDS: dict[str, str] = {
    **dict.fromkeys(("hips", "hip", "pelvis", "root", "rootjoint"), "Hips"),
    **dict.fromkeys(("spine", "spine0", "lowerback", "ab", "abdomen", "abdomen1", "waist", "torso0", "l5"), "Spine"),
    **dict.fromkeys(("chest", "spine1", "upperback", "torso", "chest1", "abdomen2", "l3"), "Chest"),
    **dict.fromkeys(("upperchest", "chest2", "spine2", "thorax", "spine3", "t8"), "UpperChest"),
    **dict.fromkeys(("neck", "neck0", "lowerneck", "neck1"), "Neck"),
    **dict.fromkeys(("head", "head0", "skull"), "Head"),
}
_LIMB_WORDS: dict[str, str] = {
    **dict.fromkeys(("clavicle", "collar", "clav", "collarbone", "shoulderblade", "scapula"), "Shoulder"),
    **dict.fromkeys(("shoulder",), "Shoulder?"),  # resolved by the side's other joints (above)
    **dict.fromkeys(("upperarm", "arm", "humerus", "uparm", "uarm", "armupper", "bicep", "shldr"), "UpperArm"),
    **dict.fromkeys(("lowerarm", "forearm", "elbow", "radius", "loarm", "farm", "armlower", "ulna"), "LowerArm"),
    **dict.fromkeys(("hand", "wrist", "palm"), "Hand"),
    **dict.fromkeys(("upperleg", "upleg", "thigh", "femur", "hip", "legupper", "uleg", "thigh1"), "UpperLeg"),
    **dict.fromkeys(("lowerleg", "leg", "knee", "shin", "calf", "tibia", "loleg", "leglower", "lleg"), "LowerLeg"),
    **dict.fromkeys(("foot", "ankle", "heel"), "Foot"),
    **dict.fromkeys(("toes", "toe", "toebase", "ball", "toe0", "toes0", "forefoot"), "Toes"),
}
#: Words around a joint's own name that say nothing of the bone.
_FILLER = re.compile(r"^(?:joint|jnt|bone|bn|def|mixamorig|bip\d*|skeleton\d*|char\d*|character\d*)$")


def _words(name: str) -> list[str]:
    """A joint name's words, lower case: namespaces (``a:b``) off, split at separators and at
    case changes (``LeftUpLeg`` -> left, up, leg; ``lHip`` -> l, hip; ``LThigh`` -> l, thigh)."""
    name = name.rsplit(":", 1)[-1]
    words = []
    for part in re.split(r"[^A-Za-z0-9]+", name):
        words += re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+\d*|[A-Z]+\d*|\d+", part)
    return [w.lower() for w in words if w]


def read_name(name: str) -> tuple[str | None, str | None]:
    """(side, bone word) of a joint name: side ``"Left"``, ``"Right"`` or None; the bone its
    words name (:data:`WORDS`; a limb's word without the side) or None."""
    words = [w for w in _words(name) if not _FILLER.match(w)]
    side = None
    for i in (0, -1):  # a side word first or last
        if words and words[i] in ("l", "r", "left", "right"):
            side = "Left" if words[i][0] == "l" else "Right"
            words.pop(i)
            break
    compact = "".join(words)
    if side is None:
        for word, s in (("left", "Left"), ("right", "Right")):
            if compact.startswith(word) and compact[len(word) :] in _LIMB_WORDS:
                side, compact = s, compact[len(word) :]
            elif compact.endswith(word) and compact[: -len(word)] in _LIMB_WORDS:
                side, compact = s, compact[: -len(word)]
        if side is None and len(compact) > 1 and compact[0] in "lr" and compact[1:] in _LIMB_WORDS:
            side, compact = ("Left" if compact[0] == "l" else "Right"), compact[1:]
    if side is not None:
        return side, _LIMB_WORDS.get(compact)
    if compact in WORDS:
        return None, WORDS[compact]
    # a joint named for the two segments it joins (pelvis_lowerback): the one it begins
    if len(words) > 1 and words[-1] in WORDS:
        return None, WORDS[words[-1]]
    return None, None


def by_names(names: tuple[str, ...], found: dict[str, int]) -> None:
    """The name passes: the common rigs' exact names, then the words of :func:`read_name`."""
    used = set(found.values())
    key = [n.lower().removeprefix("mixamorig:") for n in names]
    for bone in HUMAN_BONES:
        if bone in found:
            continue
        for candidate in JOINT_NAMES.get(bone, ()):
            j = next((j for j, k in enumerate(key) if k == candidate and j not in used), None)
            if j is not None:
                found[bone] = j
                used.add(j)
                break
    read = [read_name(n) for n in names]
    for which in _SIDES:  # "shoulder" is the collar only where the side has an upper arm of its own
        arm = any(s == which and w == "UpperArm" for s, w in read) or f"{which}UpperArm" in found
        read = [(s, ("Shoulder" if arm else "UpperArm") if s == which and w == "Shoulder?" else w) for s, w in read]
    for j, (side, word) in enumerate(read):
        if word is None or j in used:
            continue
        bone = word if side is None else f"{side}{word}"
        if bone in HUMAN_PARENT and bone not in found:
            found[bone] = j
            used.add(j)
