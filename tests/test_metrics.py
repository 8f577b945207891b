"""Reconstruction metrics: exact values on small cases, identities on real motion."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import DATA
from replay import load_motion
from stream.metrics import interpolate, reconstruction_error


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


def test_every_frame_as_a_key_is_exact():
    m = load_motion(DATA / "bvh" / "bandai_1_bow_normal_001.bvh")
    e = reconstruction_error(m.positions, np.arange(m.n_frames), m.height)
    assert e.mpjpe == 0.0 and e.rmse == 0.0
    fewer = reconstruction_error(m.positions, np.arange(0, m.n_frames, 10), m.height)
    assert 0 < fewer.mpjpe < fewer.rmse * 1.0001 + 1e-12 and fewer.mpjpe_pct < 5
