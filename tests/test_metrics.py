"""Reconstruction metrics: exact values on small cases, identities on real motion."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CMU_AMC, DATA, needs_shared

from replay import load_motion
from stream.evaluation.metrics import interpolate, reconstruction_error


def test_interpolation_is_linear_between_keys_and_held_outside():
    p = np.arange(6, dtype=float)[:, None, None] * np.array([1.0, 2.0, 0.0])  # (6, 1, 3): a straight line
    p[5] = [10, 0, 0]
    r = interpolate(p, [1, 3])
    np.testing.assert_allclose(r[:, 0, 0], [1, 1, 2, 3, 3, 3])  # held before 1 and after 3
    np.testing.assert_allclose(interpolate(p, [0, 5])[:, 0, 0], [0, 2, 4, 6, 8, 10])
    e = reconstruction_error(p, [1, 3], height=2.0)
    d = np.array([np.sqrt(5), 0, 0, 0, np.sqrt(5), np.sqrt(85)])  # frame 5 is (10, 0, 0), rebuilt as (3, 6, 0)
    assert e.worst_frame == 5 and e.max_frame_error == pytest.approx(np.sqrt(85))
    assert e.mpjpe == pytest.approx(d.mean()) and e.mpjpe_pct == pytest.approx(100 * d.mean() / 2.0)
    assert e.rmse == pytest.approx(np.sqrt((d**2).mean()))


@needs_shared
def test_every_frame_as_a_key_is_exact():
    m = load_motion(DATA / "bvh" / "bandai_1_bow_normal_001.bvh")
    e = reconstruction_error(m.positions, np.arange(m.n_frames), m.height)
    assert e.mpjpe == 0.0 and e.rmse == 0.0
    fewer = reconstruction_error(m.positions, np.arange(0, m.n_frames, 10), m.height)
    assert 0 < fewer.mpjpe < fewer.rmse * 1.0001 + 1e-12 and fewer.mpjpe_pct < 5


def test_slerp_endpoints_halfway_and_shorter_arc():
    from stream.evaluation.metrics import slerp

    q0 = np.array([0.0, 0, 0, 1])
    q1 = np.array([0.0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 degrees about z
    a = np.array([0.0, 0.5, 1.0])
    q = slerp(np.broadcast_to(q0, (3, 4)), np.broadcast_to(q1, (3, 4)), a)
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    np.testing.assert_allclose(q[2], q1, atol=1e-12)
    np.testing.assert_allclose(q[1], [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-12)  # 45 degrees
    np.testing.assert_allclose(slerp(q0, -q1, np.array(0.5)), q[1], atol=1e-12)  # -q1 is the same rotation
    np.testing.assert_allclose(slerp(q0, q0, np.array(0.3)), q0)


def test_rotation_space_reconstruction():
    from replay.kinematics import forward_kinematics
    from stream.evaluation.metrics import rotation_reconstruction_error

    m = load_motion(CMU_AMC)
    s = m.skeleton
    np.testing.assert_allclose(forward_kinematics(s.parents, m.translations, m.rotations)[0], m.positions, atol=1e-9)
    every = rotation_reconstruction_error(
        s.parents, m.rotations, m.translations, m.positions, np.arange(m.n_frames), m.height
    )
    assert every.mpjpe < 1e-9
    keys = np.arange(0, m.n_frames, 12)
    rot = rotation_reconstruction_error(s.parents, m.rotations, m.translations, m.positions, keys, m.height)
    lin = reconstruction_error(m.positions, keys, m.height)
    assert 0 < rot.mpjpe_pct < 1 and 0.5 < rot.mpjpe / lin.mpjpe < 2  # both small, of the same size (measured ~1)
    # a body that only travels (one rotation held, the root moving at constant speed) is exact from its ends
    T = 50
    rots = np.broadcast_to(m.rotations[100], (T, s.n_joints, 4))
    trans = np.broadcast_to(m.translations[100], (T, s.n_joints, 3)).copy()
    trans[:, 0] = m.translations[100, 0] + np.arange(T)[:, None] * np.array([0.3, 0.0, -0.1])
    pos, _ = forward_kinematics(s.parents, trans, rots)
    assert rotation_reconstruction_error(s.parents, rots, trans, pos, [0, T - 1], m.height).mpjpe < 1e-9
