"""A whole clip's Euler angles and forward kinematics, a block of frames at a time and the sine on
a second thread: neither changes a bit of what the readers give (the blocks are only about memory,
see ``replay.kinematics``), and a forked child still converts angles after its parent did."""

from __future__ import annotations

import itertools
import multiprocessing

import numpy as np
import pytest
from conftest import CMU_AMC, CMU_ASF, HYPOTHESIS
from hypothesis import given, settings
from hypothesis import strategies as st

from replay import kinematics, load_motion, read_bvh
from replay.data import DEMO_CLIP
from replay.kinematics import euler_components, forward_kinematics_components, frame_blocks, world_positions

TIMEOUT = 60.0


def bits(motion) -> list[bytes]:
    return [np.ascontiguousarray(a).tobytes() for a in (motion.positions, motion.rotations, motion.translations)]


@settings(max_examples=300, **HYPOTHESIS)
@given(st.integers(0, 5000), st.integers(0, 20_000), st.integers(1, 100_000))
def test_frame_blocks_cover_the_frames_once_in_order_within_the_block_size(frames, per_frame, block):
    kinematics.BLOCK_VALUES, saved = block, kinematics.BLOCK_VALUES
    try:
        blocks = list(frame_blocks(frames, per_frame))
    finally:
        kinematics.BLOCK_VALUES = saved
    assert [t for b in blocks for t in range(b.start, b.stop)] == list(range(frames))
    assert all(b.stop > b.start for b in blocks)
    step = max(1, block // max(1, per_frame))
    assert all(b.stop - b.start == step for b in blocks[:-1])  # every block but the last is full


@pytest.mark.parametrize("block", [36, 1000, 8192, 10**9])
def test_the_readers_give_the_same_bits_at_any_block_size(monkeypatch, block):
    monkeypatch.setattr(kinematics, "BLOCK_VALUES", 10**9)  # one block: the whole clip at once
    whole = [read_bvh(DEMO_CLIP), load_motion(CMU_AMC, CMU_ASF)]
    monkeypatch.setattr(kinematics, "BLOCK_VALUES", block)
    blocked = [read_bvh(DEMO_CLIP), load_motion(CMU_AMC, CMU_ASF)]
    for a, b in zip(whole, blocked):
        assert bits(a) == bits(b) and a.height == b.height


def test_world_positions_are_forward_kinematics_positions_to_the_bit():
    m = read_bvh(DEMO_CLIP)
    t = np.ascontiguousarray(m.translations.transpose(2, 1, 0))
    r = np.ascontiguousarray(m.rotations.transpose(2, 1, 0))
    positions, _ = forward_kinematics_components(m.skeleton.parents, t, r)
    out = world_positions(m.skeleton.parents, t, r)
    assert out.shape == (m.n_frames, m.skeleton.n_joints, 3) and out.flags.c_contiguous
    assert out.tobytes() == np.ascontiguousarray(positions.transpose(2, 1, 0)).tobytes()
    assert out.tobytes() == m.positions.tobytes()


@pytest.mark.parametrize("axes", ["".join(p) for p in itertools.product("XYZ", repeat=3)] + ["Z", "YX"])
def test_the_sine_on_a_second_thread_changes_no_bit(monkeypatch, axes):
    angles = np.random.default_rng(len(axes)).uniform(-720, 720, (len(axes), 31, 400))
    monkeypatch.setattr(kinematics, "THREADED_TRIG_VALUES", 10**12)
    alone = euler_components(angles, axes)
    monkeypatch.setattr(kinematics, "THREADED_TRIG_VALUES", 0)
    threaded = euler_components(angles, axes)
    assert alone.shape == (4, 31, 400) and alone.tobytes() == threaded.tobytes()
    assert np.allclose(np.einsum("i...,i...->...", alone, alone), 1.0)  # unit quaternions


def _convert(angles: np.ndarray) -> bytes:
    return euler_components(angles, "ZXY").tobytes()


def test_a_forked_child_converts_angles_after_its_parent_started_the_sine_thread():
    angles = np.random.default_rng(3).uniform(-180, 180, (3, 31, 400))
    parent = _convert(angles)  # large enough to start the parent's thread
    assert angles.size >= kinematics.THREADED_TRIG_VALUES and kinematics._SINE is not None
    with multiprocessing.get_context("fork").Pool(1) as pool:
        assert pool.apply_async(_convert, (angles,)).get(TIMEOUT) == parent
