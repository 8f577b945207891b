"""The humanoid bone map on rigs whose names the built-in table does not know: the usual spellings of
sides and anatomical words, the hierarchy alone, and the one line that says which bones a body lacks.

Each rig is the shipped CMU walk with every joint renamed as that rig's exporter names it, so the right
answer is known: the bone the walk's own (CMU ASF) names map to."""

from __future__ import annotations

import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import ALL_FILES, file_id, needs_shared

from replay import load_motion
from replay.bonemap import CORE_BONES, bone_map, map_skeleton, read_name
from replay.data import DEMO_CLIP
from replay.formats.bvh import write_bvh
from replay.playback import VmcSender

KFM = str(Path(sys.executable).parent / "kfm")

#: The shipped walk's joints (CMU ASF names) as other rigs name them; end sites follow their joint.
RIGS: dict[str, dict[str, str]] = {
    # the naming the issue found in 5 of 27 BVH files: side as a lower-case prefix, joints named
    # for the segments they join, the shoulder as the upper arm
    "issue": {
        "root": "RootJoint",
        "lowerback": "pelvis_lowerback",
        "upperback": "lowerback_torso",
        "thorax": "torso_chest",
        "lowerneck": "torso_neck",
        "upperneck": "neck_upper",
        "head": "torso_head",
        "lclavicle": "lCollar",
        "lhumerus": "lShoulder",
        "lradius": "lElbow",
        "lwrist": "lWrist",
        "lhand": "lPalm",
        "lfingers": "lFingers",
        "lthumb": "lThumb",
        "lfemur": "lHip",
        "ltibia": "lKnee",
        "lfoot": "lAnkle",
        "ltoes": "lToe",
    },
    # Blender (Rigify's metarig): .L / .R suffixes, numbered spine
    "blender": {
        "root": "hips",
        "lowerback": "spine",
        "upperback": "spine.001",
        "thorax": "spine.002",
        "lowerneck": "neck",
        "upperneck": "neck.001",
        "head": "head",
        "lclavicle": "shoulder.L",
        "lhumerus": "upper_arm.L",
        "lradius": "forearm.L",
        "lwrist": "hand.L",
        "lhand": "palm.L",
        "lfingers": "f_index.L",
        "lthumb": "thumb.L",
        "lfemur": "thigh.L",
        "ltibia": "shin.L",
        "lfoot": "foot.L",
        "ltoes": "toe.L",
    },
    # OptiTrack Motive: the skeleton's name before each bone, L/R glued on, UArm and FArm
    "motive": {
        "root": "Skeleton1_Hip",
        "lowerback": "Skeleton1_Ab",
        "upperback": "Skeleton1_Chest",
        "thorax": "Skeleton1_Chest2",
        "lowerneck": "Skeleton1_Neck",
        "upperneck": "Skeleton1_Neck2",
        "head": "Skeleton1_Head",
        "lclavicle": "Skeleton1_LShoulder",
        "lhumerus": "Skeleton1_LUArm",
        "lradius": "Skeleton1_LFArm",
        "lwrist": "Skeleton1_LHand",
        "lhand": "Skeleton1_LPalm",
        "lfingers": "Skeleton1_LFingers",
        "lthumb": "Skeleton1_LThumb",
        "lfemur": "Skeleton1_LThigh",
        "ltibia": "Skeleton1_LShin",
        "lfoot": "Skeleton1_LFoot",
        "ltoes": "Skeleton1_LToe",
    },
    # SMPL: L_ / R_ prefixes, Spine1 the lowest spine joint, the collar and the shoulder
    "smpl": {
        "root": "Pelvis",
        "lowerback": "Spine1",
        "upperback": "Spine2",
        "thorax": "Spine3",
        "lowerneck": "Neck",
        "upperneck": "Neck_2",
        "head": "Head",
        "lclavicle": "L_Collar",
        "lhumerus": "L_Shoulder",
        "lradius": "L_Elbow",
        "lwrist": "L_Wrist",
        "lhand": "L_Hand",
        "lfingers": "L_Fingers",
        "lthumb": "L_Thumb",
        "lfemur": "L_Hip",
        "ltibia": "L_Knee",
        "lfoot": "L_Ankle",
        "ltoes": "L_Foot",
    },
    # no word anyone knows: the hierarchy and the rest pose alone
    "numbered": {},
}


def _right(name: str, rig: str) -> str:
    """The rig's name for a right-side joint: its left one mirrored."""
    swaps = {"issue": ("l", "r"), "blender": (".L", ".R"), "motive": ("_L", "_R"), "smpl": ("L_", "R_")}
    a, b = swaps[rig]
    return name.replace(a, b, 1) if rig != "issue" else "r" + name[1:]


def renamed(motion, rig: str):
    """``motion`` with its joints named as ``rig`` names them."""
    table = dict(RIGS[rig])
    for left in [k for k in table if k.startswith("l") and k not in ("lowerback", "lowerneck")]:
        table["r" + left[1:]] = _right(table[left], rig)
    names = []
    for j, n in enumerate(motion.skeleton.names):
        base = n.removesuffix("_End")
        new = f"j{j}" if rig == "numbered" else table[base]
        names.append(new + "_End" if n.endswith("_End") else new)
    assert len(set(names)) == len(names)
    return replace(motion, skeleton=replace(motion.skeleton, names=tuple(names)))


@pytest.fixture(scope="module")
def walk():
    return load_motion(DEMO_CLIP)


@pytest.fixture(scope="module")
def truth(walk):
    """The walk's own map (its CMU names are in the table): bone -> joint index."""
    return dict(bone_map(walk.skeleton.names, walk.skeleton.parents))


@pytest.mark.parametrize("rig", list(RIGS))
def test_every_rig_maps_the_whole_body_to_the_joints_its_own_names_give(walk, truth, rig):
    m = map_skeleton(renamed(walk, rig).skeleton)
    got = dict(m.pairs)
    assert m.missing == ()
    for bone in CORE_BONES:  # the core bones are the same joints as by the walk's own names
        assert got[bone] == truth[bone], (bone, walk.skeleton.names[got[bone]], walk.skeleton.names[truth[bone]])
    assert len(set(got.values())) == len(got)
    assert m.guessed_sides == (rig == "numbered")  # only the rig whose names say no side


def test_the_rig_the_issue_found_goes_out_whole_over_vmc(walk):
    """Before: 'no joint stands for the hips among RootJoint, lHip, ...'; with {"RootJoint": "Hips"}: 3 bones."""
    sender = VmcSender(renamed(walk, "issue"), "127.0.0.1", 9)
    try:
        assert len(sender.bones) >= 17 and sender.map.missing == ()
        assert dict(sender.map.pairs)["LeftUpperArm"] == renamed(walk, "issue").skeleton.index("lShoulder")
    finally:
        sender.close()


@pytest.mark.parametrize(
    "name, read",
    [
        ("LeftUpLeg", ("Left", "UpperLeg")),
        ("mixamorig:RightForeArm", ("Right", "LowerArm")),
        ("lHip", ("Left", "UpperLeg")),
        ("rKnee", ("Right", "LowerLeg")),
        ("L_Ankle", ("Left", "Foot")),
        ("hand.R", ("Right", "Hand")),
        ("Elbow_l", ("Left", "LowerArm")),
        ("Skeleton1_LUArm", ("Left", "UpperArm")),
        ("Skeleton1_RThigh", ("Right", "UpperLeg")),
        ("RootJoint", (None, "Hips")),
        ("joint_Root", (None, "Hips")),
        ("pelvis_lowerback", (None, "Spine")),
        ("Hip", (None, "Hips")),
        ("Ab", (None, "Spine")),
        ("lowerback", (None, "Spine")),  # not a left "owerback"
        ("root", (None, "Hips")),  # not a right "oot"
        ("Spine1", (None, "Chest")),
        ("LeftFingerBase", ("Left", None)),
        ("Tail", (None, None)),
    ],
)
def test_joint_names_are_read_in_their_usual_spellings(name, read):
    assert read_name(name) == read


def legless(motion):
    """``motion`` without its legs (every femur, tibia, foot and toe joint gone)."""
    sk = motion.skeleton
    keep = [j for j, n in enumerate(sk.names) if not any(w in n for w in ("femur", "tibia", "foot", "toes"))]
    parents = np.array([keep.index(int(sk.parents[j])) if sk.parents[j] >= 0 else -1 for j in keep])
    cut = replace(
        sk,
        names=tuple(sk.names[j] for j in keep),
        parents=parents,
        offsets=sk.offsets[keep],
        channels=tuple(sk.channels[j] for j in keep),
        end_site=sk.end_site[keep],
    )
    parts = {k: getattr(motion, k)[:, keep] for k in ("positions", "rotations", "translations")}
    return replace(motion, skeleton=cut, height=0.0, **parts)


def test_a_body_without_legs_is_mapped_and_the_missing_bones_are_named(walk):
    m = map_skeleton(legless(walk).skeleton)
    assert {"Hips", "Spine", "Head", "LeftHand", "RightHand"} <= set(m.bones)
    assert m.missing == tuple(b for b in CORE_BONES if "Leg" in b or "Foot" in b)


def test_kfm_replay_names_the_bones_a_body_lacks_in_one_line(walk, tmp_path):
    write_bvh(tmp_path / "legless.bvh", legless(walk))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(30)
        port = rx.getsockname()[1]
        args = ["replay", str(tmp_path / "legless.bvh"), "--vmc", f"127.0.0.1:{port}", "--frames", "2", "--speed", "0"]
        out = subprocess.run([KFM, *args], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert rx.recv(65536)  # the frames went out all the same
    notes = [line for line in out.stderr.splitlines() if "not whole" in line]
    assert len(notes) == 1, out.stderr
    assert "legless.bvh stands for LeftUpperLeg, LeftLowerLeg, LeftFoot, RightUpperLeg" in notes[0]


@needs_shared
@pytest.mark.parametrize("path", ALL_FILES, ids=file_id)
def test_every_shared_rig_stripped_of_its_names_maps_by_its_hierarchy_as_by_its_names(path):
    """The hierarchy's pass alone (every joint named j0, j1, ...) finds the joints the names find, sides
    included: from the rest pose where its toes point forward, else from the first frame (Bandai's
    and LaFAN1's zero pose lays every bone along X)."""
    m = load_motion(path)
    truth = dict(bone_map(m.skeleton.names, m.skeleton.parents))
    numbered = replace(m.skeleton, names=tuple(f"j{j}" for j in range(m.skeleton.n_joints)))
    got = map_skeleton(numbered, pose=m.positions[0])
    assert got.missing == () and got.guessed_sides
    assert {b: dict(got.pairs)[b] for b in CORE_BONES} == {b: truth[b] for b in CORE_BONES}
