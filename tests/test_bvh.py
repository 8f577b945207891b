"""The BVH reader and writer: every shared file, the format's corners, bad files."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest
from conftest import BVH_FILES, DATA, file_id, needs_shared
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from replay import MocapFormatError, body_root, parse_bvh, read_bvh, write_bvh
from replay.kinematics import euler_to_quat, forward_kinematics

BVH = DATA / "bvh"


def _header_counts(path):
    text = path.read_text()
    frames = int(re.search(r"Frames:\s*(\d+)", text).group(1))
    joints = len(re.findall(r"^\s*(ROOT|JOINT)\b", text, re.M))
    ends = len(re.findall(r"^\s*End Site", text, re.M))
    return frames, joints, ends


@needs_shared
@pytest.mark.parametrize("path", BVH_FILES, ids=file_id)
def test_every_shared_bvh_loads(path):
    m = read_bvh(path)
    frames, joints, ends = _header_counts(path)
    assert m.n_frames == frames
    assert m.skeleton.n_joints == joints + ends
    assert int(m.skeleton.end_site.sum()) == ends
    assert np.isfinite(m.positions).all()
    assert m.fps in (30.0, 120.0)
    # end sites carry no channels, joints do
    assert all(bool(c) != e for c, e in zip(m.skeleton.channels, m.skeleton.end_site))


@needs_shared
def test_mixed_rotation_orders_in_one_file():
    m = read_bvh(BVH / "cmu_131_01.bvh")
    orders = {"".join(c[0] for c in ch if c.endswith("rotation")) for ch in m.skeleton.channels if ch}
    assert {"ZYX", "ZXY"} <= orders


@needs_shared
def test_bandai_six_channel_joints_and_static_root():
    m = read_bvh(BVH / "bandai_1_kick_normal_001.bvh")
    s = m.skeleton
    assert s.names[0] == "joint_Root" and s.names[body_root(s)] == "Hips"
    spine = s.index("Spine")
    assert len(s.channels[spine]) == 6
    # position channels are the local translation (here equal to the OFFSET)
    np.testing.assert_allclose(m.translations[:, spine], np.broadcast_to(s.offsets[spine], (m.n_frames, 3)), atol=1e-4)
    assert np.ptp(m.positions[:, 0], axis=0).max() == 0.0  # the extra root never moves


@needs_shared
def test_root_position_channels_replace_the_root_offset():
    # LaFAN1's root OFFSET is the first frame's position; adding both would put the body at twice the distance
    m = read_bvh(BVH / "lafan1_take.bvh")
    np.testing.assert_allclose(m.positions[0, 0], [193.614899, 90.217430, 358.243408])
    np.testing.assert_allclose(m.positions[0, 0], m.skeleton.offsets[0])


@needs_shared
def test_frame_time_without_leading_zero_and_crlf():
    m = read_bvh(BVH / "cmu_01_01.bvh")
    assert m.fps == 120.0
    crlf = read_bvh(BVH / "lafan1_take.bvh")
    assert crlf.fps == 30.0 and crlf.n_frames == 3945


SMALL = """hierarchy
ROOT hips {
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT arm
  {\tOFFSET 1 0 0
    CHANNELS 4 Xposition zROTATION Yposition Xrotation
    End Site { OFFSET 2 0 0 }
  }
}
MOTION
Frames:\t2
Frame Time:\t.5
0 0 0 90 0 0 1 0 0 0
10 0 0 0 0 0 3 90 0 0
"""


def test_the_format_not_the_examples():
    # braces on keyword lines, any case, partial channel sets, position channels on a child, CR line ends
    m = parse_bvh(SMALL.replace("\n", "\r"), "small.bvh")
    assert m.skeleton.names == ("hips", "arm", "arm_End")
    assert m.skeleton.channels[1] == ("Xposition", "Zrotation", "Yposition", "Xrotation")
    assert m.fps == 2.0
    # frame 0: hips turned 90 deg about Z, so the arm (offset x=1) sits at +y
    np.testing.assert_allclose(m.positions[0], [[0, 0, 0], [0, 1, 0], [0, 3, 0]], atol=1e-12)
    # frame 1: hips at x=10, arm's Xposition channel 3 replaces its offset, arm turned 90 deg about Z
    np.testing.assert_allclose(m.positions[1], [[10, 0, 0], [13, 0, 0], [13, 2, 0]], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    order=st.sampled_from(["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "Z", "XY", "ZXZ"]),
    angles=st.lists(st.floats(-360, 360), min_size=3, max_size=3),
)
def test_euler_angles_match_scipy(order, angles):
    a = np.array([angles[: len(order)]])
    q = euler_to_quat(a, order)
    ref = Rotation.from_euler(order, a, degrees=True).as_matrix()
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), ref, atol=1e-12)


def test_forward_kinematics_against_a_hand_computed_chain():
    parents = np.array([-1, 0, 1])
    t = np.array([[[1.0, 2, 3], [0, 1, 0], [0, 1, 0]]])
    q = np.array([[Rotation.from_euler("z", 90, degrees=True).as_quat(), [0, 0, 0, 1], [0, 0, 0, 1]]])
    pos, world = forward_kinematics(parents, t, q)
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [0, 2, 3], [-1, 2, 3]], atol=1e-12)
    np.testing.assert_allclose(world[0, 2], q[0, 0], atol=1e-12)


@needs_shared
@pytest.mark.parametrize("name", ["bandai_1_punch_normal_001.bvh", "cmu_131_01.bvh", "lafan1_take.bvh"])
def test_write_then_read_reproduces_the_poses(name):
    m = read_bvh(BVH / name)
    frames = np.arange(0, m.n_frames, 37)
    out = io.StringIO()
    write_bvh(out, m, frames=frames)
    back = parse_bvh(out.getvalue(), "roundtrip.bvh")
    assert back.skeleton.names == m.skeleton.names
    assert back.skeleton.channels == m.skeleton.channels
    assert back.n_frames == len(frames)
    np.testing.assert_allclose(back.positions, m.positions[frames], atol=1e-4 * m.height)


def test_the_whole_file_and_the_streamed_one_are_the_same_bvh_but_the_counts_padding(tmp_path):
    """BVH is written one way: write_bvh gives the bytes BvhWriter streams, frames added in runs,
    but for the room the streamed count keeps to be updated in place."""
    from replay import load_motion
    from replay.data import DEMO_CLIP
    from replay.formats.bvh import BvhWriter, local_to_channels

    m = load_motion(DEMO_CLIP)
    whole = tmp_path / "whole.bvh"
    write_bvh(whole, m)
    writer = BvhWriter(tmp_path / "streamed.bvh", m.skeleton, m.fps)
    values = local_to_channels(m.skeleton, m.translations, m.rotations)
    for lo in range(0, m.n_frames, 7):
        writer.add(values[lo : lo + 7])
        if lo % 3 == 0:
            writer.flush()
    writer.close()
    streamed = (tmp_path / "streamed.bvh").read_text()
    assert re.sub(r"Frames: (\d+) +\n", r"Frames: \1\n", streamed) == whole.read_text()
    assert f"Frames: {m.n_frames} " in streamed and f"Frames: {m.n_frames}\n" in whole.read_text()


def test_a_skeleton_listed_breadth_first_is_written_depth_first_with_its_columns_in_step():
    """A skeleton's joints need only come after their parents (a NatNet skeleton comes level by
    level); the file lists them depth first, and each joint's channel values go with it."""
    from dataclasses import replace

    from replay import load_motion
    from replay.data import DEMO_CLIP
    from replay.skeleton import Skeleton

    m = load_motion(DEMO_CLIP)
    s = m.skeleton
    depth = np.zeros(s.n_joints, dtype=int)
    for j in range(1, s.n_joints):
        depth[j] = depth[s.parents[j]] + 1
    order = np.argsort(depth, kind="stable")  # breadth first: level by level
    assert not np.array_equal(order, np.arange(s.n_joints))
    where = np.argsort(order)
    parents = np.array([-1] + [where[s.parents[j]] for j in order[1:]])
    bfs = Skeleton(
        tuple(s.names[j] for j in order),
        parents,
        s.offsets[order],
        tuple(s.channels[j] for j in order),
        s.end_site[order],
    )
    motion = replace(m, skeleton=bfs, positions=m.positions[:, order], rotations=m.rotations[:, order])
    motion = replace(motion, translations=m.translations[:, order])
    out = io.StringIO()
    write_bvh(out, motion, frames=np.arange(0, m.n_frames, 50))
    back = parse_bvh(out.getvalue(), "bfs.bvh")
    np.testing.assert_allclose(
        back.positions[:, [back.skeleton.index(n) for n in s.names]], m.positions[::50], atol=1e-4 * m.height
    )


def _error(text: str) -> MocapFormatError:
    with pytest.raises(MocapFormatError) as info:
        parse_bvh(text, "bad.bvh")
    return info.value


def test_truncated_file_names_the_last_line():
    lines = SMALL.splitlines()
    e = _error("\n".join(lines[:-1]) + "\n" + lines[-1][:7])
    assert (e.path, e.line) == ("bad.bvh", 15)
    assert "expected 10 channel values, found 3" in e.reason and "truncated" in e.reason


def test_missing_frames_are_truncation():
    e = _error("\n".join(SMALL.splitlines()[:-1]))
    assert "truncated" in e.reason and "Frames says 2" in e.reason


def test_wrong_channel_count_and_non_numeric_value():
    e = _error(
        SMALL.replace("CHANNELS 4 Xposition zROTATION Yposition Xrotation", "CHANNELS 3 Xposition zROTATION Yposition")
    )
    assert e.line == 14 and "expected 9 channel values, found 10" in e.reason
    e = _error(SMALL.replace("10 0 0 0 0 0 3 90 0 0", "10 0 0 0 zero 0 3 90 0 0"))
    assert e.line == 15 and "non-numeric value 'zero'" in e.reason
    e = _error(SMALL.replace("CHANNELS 4 Xposition", "CHANNELS 4 Wposition"))
    assert e.line == 7 and "unknown channel 'Wposition'" in e.reason


def test_missing_motion_and_nan():
    e = _error(SMALL[: SMALL.index("MOTION")])
    assert "no MOTION section" in e.reason
    e = _error(SMALL.replace("10 0 0 0 0 0 3 90 0 0", "10 0 0 0 nan 0 3 90 0 0"))
    assert e.line == 15 and "non-finite" in e.reason
    assert str(e).startswith("bad.bvh:15: ")


def test_missing_file_is_a_format_error(tmp_path):
    with pytest.raises(MocapFormatError, match="No such file"):
        read_bvh(tmp_path / "nothing.bvh")
