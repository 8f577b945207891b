"""ASF/AMC: every shared skeleton and trial, the format's corners, bad files, and
the cross-format check against BVH conversions of the same trials."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import AMC_FILES, BVH_FILES, CMU_AMC, CMU_ASF, DATA, file_id, needs_shared
from scipy.spatial.transform import Rotation

from replay import AMC_DEFAULT_FPS, MocapFormatError, find_asf, load_motion, read_amc, read_asf
from replay.formats.asfamc import parse_asf
from replay.kinematics import forward_kinematics

ASFAMC = DATA / "asfamc"


@needs_shared
@pytest.mark.parametrize("path", AMC_FILES, ids=file_id)
def test_every_shared_trial_loads(path):
    m = read_amc(path, find_asf(path))
    text = path.read_bytes().decode("latin-1")
    last = int(re.findall(r"^\s*(\d+)\s*$", text, re.M)[-1])
    assert m.n_frames == last  # frames are numbered from 1
    assert m.fps == AMC_DEFAULT_FPS
    assert m.unit == "cmu" and m.metres_per_unit == pytest.approx(0.0254 / 0.45)
    assert np.isfinite(m.positions).all()
    asf = read_asf(find_asf(path))
    # one joint per bone plus the root, and an end site per leaf bone
    bones = len(re.findall(r"^\s*begin", find_asf(path).read_text(encoding="latin-1"), re.M)) - 1  # minus :hierarchy's
    assert m.skeleton.n_joints - int(m.skeleton.end_site.sum()) == bones + 1
    assert set(asf.dof) == set(n for n, e in zip(m.skeleton.names, m.skeleton.end_site) if not e)


@needs_shared
def test_dof_subsets_and_root_order():
    asf = read_asf(ASFAMC / "hdm05" / "HDM_dg.asf")
    assert asf.dof["root"] == ("tx", "ty", "tz", "rx", "ry", "rz")
    assert asf.dof["lfemur"] == ("rx", "ry", "rz") and asf.dof["ltibia"] == ("rx",) and asf.dof["lfoot"] == ("rx", "rz")
    assert asf.dof["lhipjoint"] == ()


@needs_shared
def test_latin1_header_and_frame_rate_flag():
    path = ASFAMC / "hdm05" / "HDM_dg_06-03_03_120.amc"
    assert b"\xfc" in path.read_bytes()[:64]  # the 'ü' of "für Bonn", not UTF-8
    assert load_motion(path).n_frames == 202
    assert load_motion(path, fps=60).fps == 60.0


def _asf_lines() -> list[str]:
    return (CMU_ASF).read_text(encoding="latin-1").splitlines()


def test_comment_lines_anywhere_in_the_header():
    lines = _asf_lines()
    commented = []
    for line in lines:
        commented.append(line)
        commented.append("# a comment line")
    a, b = parse_asf(lines, "16.asf"), parse_asf(commented, "16c.asf")
    assert a.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(a.skeleton.offsets, b.skeleton.offsets)


def test_units_length_scales_nothing_but_the_unit():
    lines = [
        line.replace("length 0.45", "length 1.0") if line.strip() == "length 0.45" else line for line in _asf_lines()
    ]
    asf = parse_asf(lines, "inches.asf")
    m = read_amc(CMU_AMC, asf)
    assert m.unit == "in" and m.metres_per_unit == 0.0254


def _amc_error(tmp_path, edit) -> MocapFormatError:
    src = CMU_AMC
    lines = src.read_bytes().decode("latin-1").splitlines()
    bad = tmp_path / "bad.amc"
    bad.write_text("\n".join(edit(lines)) + "\n", encoding="latin-1")
    with pytest.raises(MocapFormatError) as info:
        read_amc(bad, CMU_ASF)
    assert info.value.path == str(bad)
    return info.value


def test_bad_amc_files(tmp_path):
    # line 4 is frame 1's number, line 5 its root, line 6 its lowerback
    e = _amc_error(tmp_path, lambda ls: ls[:5] + ["tail 1 2 3"] + ls[6:])
    assert e.line == 6 and "bone 'tail' is not in the skeleton" in e.reason
    e = _amc_error(tmp_path, lambda ls: ls[:5] + ["lowerback 1 2"] + ls[6:])
    assert e.line == 6 and "needs 3 values, found 2" in e.reason
    e = _amc_error(tmp_path, lambda ls: ls[:5] + ["lowerback 1 x 2"] + ls[6:])
    assert e.line == 6 and "non-numeric value 'x'" in e.reason
    e = _amc_error(tmp_path, lambda ls: ls[:6] + [ls[5]] + ls[6:])
    assert e.line == 7 and "bone 'lowerback' appears twice in frame 1" in e.reason
    e = _amc_error(tmp_path, lambda ls: ls[:-5])  # the last frame lacks bones
    assert "frame 471 has no values for bone" in e.reason
    e = _amc_error(tmp_path, lambda ls: ls[:3])
    assert "no frames" in e.reason


def test_bad_asf(tmp_path):
    lines = _asf_lines()
    i = next(k for k, line in enumerate(lines) if line.strip().startswith("root lhipjoint"))
    with pytest.raises(MocapFormatError, match=rf"x\.asf:{i + 1}: hierarchy names unknown bone 'tail'"):
        parse_asf(lines[:i] + [lines[i] + " tail"] + lines[i + 1 :], "x.asf")
    with pytest.raises(MocapFormatError, match="no :hierarchy section"):
        parse_asf(lines[: lines.index(":hierarchy")], "x.asf")


def test_asf_is_found_beside_the_trial(tmp_path):
    (tmp_path / "a.amc").write_text("1\n")
    with pytest.raises(MocapFormatError, match="no .asf skeleton"):
        load_motion(tmp_path / "a.amc")
    (tmp_path / "x.asf").write_text("")
    (tmp_path / "y.asf").write_text("")
    with pytest.raises(MocapFormatError, match="2 .asf files"):
        load_motion(tmp_path / "a.amc")


# Cross-format: the same trials as AMC and as community BVH conversions.

CGSPEED = {  # cgspeed BVH joint -> ASF bone (a joint sits at its bone's start)
    "Hips": "root",
    "LHipJoint": "lhipjoint",
    "LeftUpLeg": "lfemur",
    "LeftLeg": "ltibia",
    "LeftFoot": "lfoot",
    "LeftToeBase": "ltoes",
    "RHipJoint": "rhipjoint",
    "RightUpLeg": "rfemur",
    "RightLeg": "rtibia",
    "RightFoot": "rfoot",
    "RightToeBase": "rtoes",
    "LowerBack": "lowerback",
    "Spine": "upperback",
    "Spine1": "thorax",
    "Neck": "lowerneck",
    "Neck1": "upperneck",
    "Head": "head",
    "LeftShoulder": "lclavicle",
    "LeftArm": "lhumerus",
    "LeftForeArm": "lradius",
    "LeftHand": "lwrist",
    "LeftFingerBase": "lhand",
    "LFingers": "lfingers",
    "LThumb": "lthumb",
    "RightShoulder": "rclavicle",
    "RightArm": "rhumerus",
    "RightForeArm": "rradius",
    "RightHand": "rwrist",
    "RightFingerBase": "rhand",
    "RFingers": "rfingers",
    "RThumb": "rthumb",
}


@needs_shared
def test_cmu_01_01_amc_and_cgspeed_bvh_agree():
    amc = load_motion(ASFAMC / "cmu_01" / "01_01.amc")
    bvh = load_motion(DATA / "bvh" / "cmu_01_01.bvh")
    assert bvh.n_frames == amc.n_frames + 1  # the BVH starts with a synthetic T-pose
    assert bvh.unit == amc.unit == "cmu"
    ib = [bvh.skeleton.index(k) for k in CGSPEED]
    ia = [amc.skeleton.index(v) for v in CGSPEED.values()]
    _, wa = forward_kinematics(amc.skeleton.parents, amc.translations, amc.rotations)
    _, wb = forward_kinematics(bvh.skeleton.parents, bvh.translations, bvh.rotations)
    qa, qb = wa[:, ia].reshape(-1, 4), wb[1:, ib].reshape(-1, 4)
    angle = np.rad2deg((Rotation.from_quat(qa).inv() * Rotation.from_quat(qb)).magnitude())
    assert angle.max() < 0.01  # every joint's world orientation, every frame
    # positions agree from the legs up to the thorax ...
    lower = [
        k
        for k, v in enumerate(CGSPEED.values())
        if v
        in (
            "root",
            "lhipjoint",
            "lfemur",
            "ltibia",
            "lfoot",
            "ltoes",
            "rhipjoint",
            "rfemur",
            "rtibia",
            "rfoot",
            "rtoes",
            "lowerback",
            "upperback",
            "thorax",
        )
    ]
    d = np.linalg.norm(amc.positions[:, ia] - bvh.positions[1:, ib], axis=-1)
    assert d[:, lower].max() < 1e-4 * amc.height
    # ... and above it the conversion drops the thorax bone (Neck has OFFSET 0 0 0 from Spine1), so the neck
    # is displaced by exactly that bone's length in every frame
    thorax = next(b for b in amc.skeleton.names if b == "lowerneck")
    neck = list(CGSPEED.values()).index(thorax)
    np.testing.assert_allclose(d[:, neck], 2.06488, atol=1e-3)


@needs_shared
def test_cmu_16_15_amc_and_motionbuilder_bvh_agree():
    amc = load_motion(CMU_AMC)
    bvh = load_motion(DATA / "bvh" / "cmu_16_15_mb75.bvh")
    assert bvh.n_frames == amc.n_frames and bvh.unit == "cm" and amc.unit == "cmu"
    names = [n for n in bvh.skeleton.names if n in amc.skeleton.names and not n.endswith("_end")]
    pa = amc.positions[:, [amc.skeleton.index(n) for n in names]] * amc.metres_per_unit
    pb = bvh.positions[:, [bvh.skeleton.index(n) for n in names]] * bvh.metres_per_unit
    d = np.linalg.norm(pa - pb, axis=-1) / (amc.height * amc.metres_per_unit)
    assert len(names) == 29
    # the AMC's left arm is at rest (all zeros) in its first two frames and jumps at frame 2; the
    # MotionBuilder conversion smooths that glitch over frames 1-7, so compare from frame 8 on
    assert np.median(d[8:]) < 1e-3
    assert d[8:].max() < 0.015  # under 1.5% of body height everywhere else
    assert d[:8].max() > 0.1


@needs_shared
def test_cross_format_files_exist():
    assert {p.name for p in BVH_FILES} >= {"cmu_01_01.bvh", "cmu_16_15_mb75.bvh"}


@needs_shared
def test_fast_and_line_by_line_amc_paths_agree():
    from replay.formats.asfamc import _amc_frames, _amc_frames_regular

    path = ASFAMC / "hdm05" / "HDM_dg_06-03_03_120.amc"
    asf = read_asf(ASFAMC / "hdm05" / "HDM_dg.asf")
    lines = path.read_bytes().decode("latin-1").splitlines()
    first = next(i for i, line in enumerate(lines) if line.strip().isdigit())
    fast, slow = _amc_frames_regular(lines, first, asf, str(path)), _amc_frames(lines, first, asf, str(path))
    assert fast is not None and fast[1] == slow[1] == 202
    assert fast[0].keys() == slow[0].keys()
    for name in fast[0]:
        np.testing.assert_array_equal(fast[0][name], slow[0][name])
