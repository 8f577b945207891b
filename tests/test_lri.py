"""LRI and Cartesian features: invariances, degenerate poses, continuity through straight limbs."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from conftest import ALL_FILES, DATA, file_id, needs_shared
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from replay import load_motion
from replay.kinematics import forward_kinematics, quat_mul
from stream import BLEND, LRI, Cartesian, feature_graph


@cache
def motion(name: str):
    return load_motion(DATA / name)


POSE_SOURCES = [
    "bvh/cmu_13_29.bvh",
    "bvh/bandai_1_kick_normal_001.bvh",
    "asfamc/cmu_135/135_06-martialArts.amc",
    "bvh/lafan1_take.bvh",
]

unit_quaternion = st.lists(st.floats(-1, 1), min_size=4, max_size=4).map(np.array)


@needs_shared
@settings(max_examples=40, deadline=None)
@given(
    source=st.sampled_from(POSE_SOURCES),
    frame=st.integers(0, 10_000),
    q=unit_quaternion,
    shift=st.lists(st.floats(-1000, 1000), min_size=3, max_size=3),
    edges=st.booleans(),
)
def test_invariant_to_a_global_rotation_and_translation(source, frame, q, shift, edges):
    assume(np.linalg.norm(q) > 0.1)
    m = motion(source)
    pose = m.positions[frame % m.n_frames : frame % m.n_frames + 1]
    moved = pose @ Rotation.from_quat(q / np.linalg.norm(q)).as_matrix().T + np.array(shift)
    lri = LRI(m.skeleton, edges=edges)
    assert np.abs(lri(moved) - lri(pose)).max() <= 1e-9


@needs_shared
@settings(max_examples=20, deadline=None)
@given(source=st.sampled_from(POSE_SOURCES), frame=st.integers(0, 10_000), scale=st.floats(0.01, 100))
def test_connection_coefficients_ignore_scale_and_cartesian_ignores_translation(source, frame, scale):
    m = motion(source)
    pose = m.positions[frame % m.n_frames : frame % m.n_frames + 1]
    lri = LRI(m.skeleton)
    assert np.abs(lri(pose * scale) - lri(pose)).max() <= 1e-9
    cart = Cartesian(m.skeleton)
    assert np.abs(cart(pose + 123.0) - cart(pose)).max() <= 1e-9


@needs_shared
@pytest.mark.parametrize("path", ALL_FILES, ids=file_id)
def test_finite_on_every_real_file(path):
    m = load_motion(path)
    X = LRI(m.skeleton, edges=True)(m.positions)
    assert X.shape == (m.n_frames, LRI(m.skeleton, edges=True).n_features)
    assert np.isfinite(X).all()


def _rest(m):
    """The skeleton's rest pose (zero rotations): a T-pose on CMU skeletons."""
    t = np.broadcast_to(m.skeleton.offsets, (1,) + m.skeleton.offsets.shape)
    q = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (1, m.skeleton.n_joints, 4))
    return forward_kinematics(m.skeleton.parents, t, q)[0]


@needs_shared
@pytest.mark.parametrize("source", ["bvh/cmu_01_01.bvh", "asfamc/cmu_16/16_15.amc", "bvh/bandai_1_bow_normal_001.bvh"])
def test_finite_on_degenerate_poses(source):
    m = motion(source)
    lri = LRI(m.skeleton, edges=True)
    rest = _rest(m)[0]
    rng = np.random.default_rng(0)
    collapsed = rest.copy()
    for j in rng.choice(np.arange(1, len(rest)), size=len(rest) // 3, replace=False):
        collapsed[j] = collapsed[m.skeleton.parents[j]]  # coincident with its parent
    line = np.zeros_like(rest)
    line[:, 0] = np.arange(len(rest))  # every joint on one line
    poses = np.stack([rest, np.zeros_like(rest), collapsed, line, m.positions[0]])  # T-pose, all coincident, ...
    assert np.isfinite(lri(poses)).all()
    assert np.isfinite(Cartesian(m.skeleton)(poses)).all()


def _sweep(m, joint, axis, step_deg, span=20.0):
    """Rotate one joint from -span to +span degrees about a local axis, rest of the pose fixed."""
    theta = np.arange(-span, span + step_deg / 2, step_deg)
    t = np.repeat(m.translations[:1], len(theta), axis=0)
    q = np.repeat(m.rotations[:1], len(theta), axis=0)
    j = m.skeleton.index(joint)
    q[:, j] = quat_mul(q[:, j], Rotation.from_rotvec(np.outer(np.deg2rad(theta), axis)).as_quat())
    return forward_kinematics(m.skeleton.parents, t, q)[0]


@needs_shared
@pytest.mark.parametrize(
    "joint, axis",
    [("LeftForeArm", (0, 0, 1)), ("LeftForeArm", (0, 1, 0)), ("RightLeg", (1, 0, 0)), ("RightLeg", (0, 0, 1))],
)
def test_a_limb_swept_through_straight_does_not_jump(joint, axis):
    # Frame 0 of the cgspeed CMU files is a T-pose: arms and legs straight. Sweep an elbow or a knee
    # through straight, 0.05 degrees a frame. The swept joint's normal turns at most 2/lambda times the
    # bend (module docstring) on top of the bone's own turn, and frames below it inherit that turn
    # through the carried normal; a coefficient compares two frames (or a frame and a bone), so it moves
    # by at most the sum of their turns: 2 (1 + 2/lambda) dtheta.
    m = motion("bvh/cmu_01_01.bvh")
    step = 0.05
    poses = _sweep(m, joint, np.array(axis, float), step)
    bound = 2 * (1 + 2 / BLEND) * np.deg2rad(step)
    jump = np.abs(np.diff(LRI(m.skeleton)(poses), axis=0)).max()
    assert jump <= bound
    # the plain bend normal flips through straight: the same sweep jumps by a whole unit
    plain = np.abs(np.diff(LRI(m.skeleton, blend=0)(poses), axis=0)).max()
    assert plain > 1.0


@needs_shared
def test_a_non_rigid_change_changes_the_features():
    m = motion("bvh/cmu_13_29.bvh")
    poses = _sweep(m, "LeftLeg", np.array([1.0, 0, 0]), 30.0, span=30.0)  # knee at -30, 0, +30 degrees
    X = LRI(m.skeleton)(poses)
    assert np.abs(X[0] - X[1]).max() > 0.2 and np.abs(X[2] - X[1]).max() > 0.2
    C = Cartesian(m.skeleton)(poses)
    assert np.abs(C[0] - C[1]).max() > 0.05 * m.height


@needs_shared
def test_feature_graph_leaves_out_what_carries_no_pose():
    bandai = motion("bvh/bandai_1_kick_normal_001.bvh").skeleton
    joints, parent = feature_graph(bandai)
    names = [bandai.names[j] for j in joints]
    assert names[0] == "Hips" and "joint_Root" not in names  # the static extra root
    assert not any(bandai.end_site[joints])
    cmu = motion("bvh/cmu_01_01.bvh").skeleton
    names = [cmu.names[j] for j in feature_graph(cmu)[0]]
    assert "LHipJoint" not in names and "LeftUpLeg" in names  # zero-length bones merged into their parent
    asf = motion("asfamc/cmu_16/16_15.amc").skeleton
    joints, parent = feature_graph(asf)
    names = [asf.names[j] for j in joints]
    # the neck and both clavicles start at the same point: one vertex with four neighbours
    assert "lowerneck" in names and "lclavicle" not in names and "rclavicle" not in names
    neck = names.index("lowerneck")
    assert sorted(names[k] for k in np.flatnonzero(parent == neck)) == ["lhumerus", "rhumerus", "upperneck"]


@needs_shared
def test_feature_count_and_layout():
    m = motion("bvh/cmu_01_01.bvh")
    lri = LRI(m.skeleton)
    framed = int((lri.degree >= 2).sum())
    leaves = int((lri.degree == 1).sum())
    assert lri.n_features == 9 * framed + 3 * leaves == 159
    assert LRI(m.skeleton, edges=True).n_features == 159 + 3 * framed
    F = lri.frames(m.positions[5:7])
    fr = lri.degree >= 2
    # every frame of a joint with two or more neighbours is a rotation
    R = F[:, fr]
    np.testing.assert_allclose(np.einsum("tvji,tvjk->tvik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
