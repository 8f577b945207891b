"""The data model: validation, read-only arrays, body height across units and poses."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ALL_FILES, DATA, file_id, needs_shared

from replay import Motion, Skeleton, body_height, load_motion
from replay.skeleton import _bone_lengths, guess_unit


def _skeleton(**kw):
    args = dict(
        names=("hips", "knee", "foot"),
        parents=np.array([-1, 0, 1]),
        offsets=np.zeros((3, 3)),
        channels=(("Xposition",), ("Zrotation",), ()),
        end_site=np.array([False, False, True]),
    )
    args.update(kw)
    return Skeleton(**args)


def test_skeleton_validation():
    with pytest.raises(ValueError, match="each parent before its children"):
        _skeleton(parents=np.array([-1, 2, 0]))
    with pytest.raises(ValueError, match="one root first"):
        _skeleton(parents=np.array([-1, -1, 1]))
    with pytest.raises(ValueError, match="names must be unique"):
        _skeleton(names=("a", "a", "b"))
    with pytest.raises(ValueError, match="3 rows"):
        _skeleton(offsets=np.zeros((2, 3)))


@needs_shared
def test_motion_arrays_are_read_only_and_checked():
    m = load_motion(DATA / "bvh" / "bandai_1_bow_normal_001.bvh")
    with pytest.raises(ValueError, match="read-only"):
        m.positions[0, 0, 0] = 1.0
    with pytest.raises(ValueError, match="positions must have shape"):
        Motion(m.skeleton, m.positions[:, :3], m.rotations, m.translations, 30.0, "cm", 0.01)
    with pytest.raises(ValueError, match="fps must be positive"):
        Motion(m.skeleton, m.positions, m.rotations, m.translations, 0.0, "cm", 0.01)
    part = m.frames(slice(10, 20))
    assert part.n_frames == 10 and part.height == m.height


@needs_shared
@pytest.mark.parametrize("path", ALL_FILES, ids=file_id)
def test_body_height_is_a_human_height_in_every_unit(path):
    m = load_motion(path)
    metres = m.height * m.metres_per_unit
    assert 1.4 < metres < 2.0, f"{metres:.2f} m"


@needs_shared
def test_body_height_ignores_the_pose_and_scales_with_the_unit():
    m = load_motion(DATA / "bvh" / "cmu_13_29.bvh")  # jumping jacks, twists, squats
    halves = [body_height(m.skeleton, m.positions[s], m.translations[s]) for s in (slice(0, 2000), slice(2000, None))]
    assert halves[0] == pytest.approx(halves[1], rel=1e-9)
    assert body_height(m.skeleton, m.positions * 100, m.translations * 100) == pytest.approx(100 * m.height)
    # one skeleton, different clips: the same height
    heights = [
        load_motion(DATA / "bvh" / n).height
        for n in (
            "bandai_1_kick_normal_001.bvh",
            "bandai_1_punch_normal_001.bvh",
            "bandai_2_wave-both-hands_normal_001.bvh",
        )
    ]
    assert max(heights) == pytest.approx(min(heights), rel=1e-6)


@pytest.mark.parametrize("frames", [1, 100, 101])
@pytest.mark.parametrize("layout", ["frame-major", "component-major"])
def test_the_bone_lengths_are_the_median_norms_to_the_bit(frames, layout):
    rng = np.random.default_rng(frames)
    t = np.broadcast_to(rng.normal(size=(1, 31, 3)) * 10, (frames, 31, 3)).copy()
    t[:, [0, 7]] += rng.normal(size=(frames, 2, 3))  # two joints move (a root, a stretching bone)
    if layout == "component-major":  # as the readers build them: (T, J, 3) views of (3, J, T)
        t = np.ascontiguousarray(t.transpose(2, 1, 0)).transpose(2, 1, 0)
    median = np.median(np.linalg.norm(t, axis=-1), axis=0)
    assert _bone_lengths(t).tobytes() == median.tobytes()
    still = t.copy()
    still[:, 7] = t[0, 7]
    assert _bone_lengths(still).tobytes() == np.median(np.linalg.norm(still, axis=-1), axis=0).tobytes()


def test_unit_guess():
    assert guess_unit(175.0) == "cm"
    assert guess_unit(1.75) == "m"
    assert guess_unit(31.0) == "cmu"
    assert guess_unit(68.0) == "in"
