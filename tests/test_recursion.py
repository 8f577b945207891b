"""The keyer's compiled loop (numba) against its numpy loop: the same keys, verdicts and state, bit for
bit, on random streams with lost frames, at any parameters and batching, and the same events from the
processor on real clips; numba optional, and off with KFM_NUMBA=0."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ALL_FILES, CMU_AMC, DATA, HYPOTHESIS, file_id
from hypothesis import given, settings
from hypothesis import strategies as st

from replay import load_motion
from replay.data import DEMO_CLIP
from stream.live import keyer as keyer_module
from stream.live import recursion
from stream.live.candidates import CandidateTracker
from stream.live.config import CandidateConfig, ProcessorConfig
from stream.live.keyer import Keyer
from stream.live.processor import KeyframeProcessor

needs_numba = pytest.mark.skipif(not recursion.AVAILABLE, reason="numba is not installed (the fast extra)")


def state(k: Keyer) -> tuple:
    n = k._n
    return (
        k._root,
        k._prev,
        k.committed,
        k._F[:n].tolist(),
        k._bp[:n].tolist(),
        k._anc[:n].tolist(),
        k._aseq[:n].tolist(),
    )


def both(x, seq, cuts, **params):
    """Each loop's keys, verdicts and state after every push (and the flush)."""
    runs = []
    for compiled in (False, True):
        tracker = CandidateTracker(params.pop("announce", 2), params.pop("tolerance", 3)) if "track" in params else None
        k = Keyer(x.shape[1], **{p: v for p, v in params.items() if p != "track"}, tracker=tracker, compiled=compiled)
        trail = []
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            out = k.push(x[lo:hi], seq[lo:hi])
            trail.append((out.keys, out.verdicts, state(k)))
        out = k.flush()
        trail.append((out.keys, out.verdicts))
        runs.append(trail)
    return runs


@needs_numba
@settings(max_examples=300, **HYPOTHESIS)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 400),
    st.integers(1, 40),
    st.integers(1, 6),
    st.floats(0.01, 1000.0),
    st.floats(0.0, 5.0),
    st.sampled_from(["open", "newest"]),
    st.lists(st.integers(0, 400), max_size=8),
    st.booleans(),
)
def test_the_compiled_loop_is_the_numpy_loop_bit_for_bit(seed, n, commit, span, cost, charge, rule, cuts, track):
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(size=(n, 6)), axis=0)
    seq = np.cumsum(rng.choice([1, 1, 1, 2, 5, 40], size=n))  # lost frames, short and long gaps
    cuts = [0, *sorted({c % n for c in cuts} - {0}), n]
    params = dict(key_cost=cost, commit_after=commit, max_span=commit * span + 1, open_charge=charge, rule=rule)
    numpy_run, compiled_run = both(x, seq, cuts, **params, **({"track": True} if track else {}))
    assert compiled_run == numpy_run


@needs_numba
def test_the_processor_gives_the_same_events_with_either_loop(monkeypatch):
    """Every field but the wall-clock latency, on real clips fed whole and a few frames at a time."""
    clips = [DEMO_CLIP]
    if DATA.is_dir():
        clips += [DATA / "bvh" / name for name in ("cmu_13_29.bvh", "bandai_1_dance-short_normal_001.bvh")]
    made = Keyer.__init__

    def events(motion, compiled: bool, step: int) -> list[dict]:
        monkeypatch.setattr(Keyer, "__init__", lambda self, *a, **k: made(self, *a, **{**k, "compiled": compiled}))
        p = KeyframeProcessor(motion.skeleton, motion.fps, "s", ProcessorConfig(candidates=CandidateConfig()))
        out = [e for i in range(0, motion.n_frames, step) for e in p.learn_many(motion.positions[i : i + step])]
        return [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in out + p.flush()]

    for clip in clips:
        m = load_motion(clip)
        expected = events(m, False, m.n_frames)
        assert len(expected) > 20
        assert events(m, True, m.n_frames) == expected, clip
        assert events(m, True, 7) == expected, clip


def test_numba_is_optional_and_can_be_turned_off():
    code = "from stream.live import recursion, keyer; print(recursion.AVAILABLE, keyer.Keyer(3, 1.0, 2, 5).compiled)"
    env = {**os.environ, "KFM_NUMBA": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["False", "False"], out.stderr


def test_asking_for_the_compiled_loop_without_numba_says_why(monkeypatch):
    monkeypatch.setattr(recursion, "AVAILABLE", False)
    with pytest.raises(ValueError, match="compiled=True needs numba"):
        Keyer(3, 1.0, 2, 5, compiled=True)
    assert not keyer_module.Keyer(3, 1.0, 2, 5).compiled


# -- the LRI of one frame --------------------------------------------------------------------------------


def one_by_one(lri, positions) -> np.ndarray:
    return np.concatenate([lri(positions[i : i + 1]) for i in range(len(positions))])


def array_path(lri, positions) -> np.ndarray:
    """LRI's array path for each frame alone (the compiled one turned off)."""
    one, lri._one = lri._one, None
    try:
        return one_by_one(lri, positions)
    finally:
        lri._one = one


@needs_numba
@pytest.mark.parametrize("path", [DEMO_CLIP, CMU_AMC, *ALL_FILES], ids=file_id)
def test_one_frames_lri_compiled_is_the_array_paths_bit_for_bit(path):
    """Every skeleton of the shared set and the shipped clips: a lone frame's features from the compiled
    loop have the array path's bits (signed zeros too), on the file's frames and on degenerate poses
    (every joint at one point; a limb folded back; random points), and the batched path's values."""
    from stream.features.lri import LRI

    m = load_motion(path)
    lri = LRI(m.skeleton)
    assert lri._one is not None
    rng = np.random.default_rng(0)
    frames = m.positions[:: max(1, m.n_frames // 40)][:40].astype(np.float64)
    odd = np.stack(
        [
            np.zeros_like(frames[0]),
            frames[0] * [1.0, 0.0, 0.0],  # every joint on a line
            frames[0] * [0.0, 1.0, 0.0],  # on the vertical: dot products of signed zeros
            rng.normal(size=frames[0].shape) * 30.0,
            np.round(frames[0] / 50.0) * 50.0,  # coincident joints, right angles
        ]
    )
    for poses in (frames, odd):
        a, b = one_by_one(lri, poses), array_path(lri, poses)
        assert a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))
    assert np.array_equal(one_by_one(lri, frames), lri(frames))  # and the batch's values


@needs_numba
@pytest.mark.parametrize("path", [DEMO_CLIP, CMU_AMC, *ALL_FILES], ids=file_id)
def test_the_compiled_blocks_lri_is_the_array_paths_bit_for_bit(path):
    """The live processor's blocks (``LRI(compiled=True)``): the same bits as the array path on
    the whole file, on degenerate poses, on a block of one pose repeated and on no frames."""
    from stream.features.lri import LRI

    m = load_motion(path)
    compiled, plain = LRI(m.skeleton, compiled=True), LRI(m.skeleton)
    assert compiled.compiled and not plain.compiled
    rng = np.random.default_rng(1)
    frames = m.positions.astype(np.float32).astype(np.float64)  # as the processor rounds them
    # degenerate poses after a real one: the loop's scratch arrays carry nothing from frame to frame
    odd = np.stack([frames[0], np.zeros_like(frames[0]), frames[0] * [0.0, 1.0, 0.0], rng.normal(size=frames[0].shape)])
    for poses in (frames, odd, np.repeat(frames[:1], 3, axis=0), frames[:2]):
        a, b = compiled(poses), plain(poses)
        assert a.shape == b.shape == (len(poses), plain.n_features)
        assert np.array_equal(a.view(np.int64), b.view(np.int64))
    assert compiled(frames[:0]).shape == (0, plain.n_features)
    # the loop reads joints by index, unchecked: a block or a frame short of joints is refused first
    top = int(compiled.joints.max())  # the last feature joint
    for short in (frames[:5, :top], frames[:1, :top], frames[:5, :, :2]):
        with pytest.raises(ValueError, match="fewer joints|shape"):
            compiled(short)


@needs_numba
def test_the_warm_up_compiles_both_loops_before_the_first_frame():
    """A live process's first frame and first sample find their loops compiled (or loaded) already."""
    code = (
        "from stream.live.processor import warm_up; warm_up()\n"
        "from stream.live import recursion; from stream.features import lri_frame\n"
        "print(len(recursion._loop.signatures), len(recursion._paths.signatures),"
        " len(lri_frame._features_many.signatures))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["1", "1", "1"], out.stderr
