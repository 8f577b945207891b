"""The selection plot shows the live selector's own signal: the error selector's reconstruction error
by the committed keys (stream.view.signals.KeyedError) and its key price, the thesis rule's cosine score."""

from __future__ import annotations

import numpy as np
import pytest

from stream.selection.interpolation import interpolate
from stream.view.signals import SIGNALS, KeyedError


def rebuilt_error(positions, keys, joints):
    off = (positions - interpolate(positions, keys))[:, joints]
    return np.sqrt((off**2).sum(axis=2).mean(axis=1))


@pytest.mark.parametrize("keys_first", [0, 2, 5])
def test_keyed_error_is_the_interpolation_error_whatever_order_frames_and_keys_come_in(keys_first):
    rng = np.random.default_rng(keys_first)
    positions = rng.normal(size=(200, 6, 3))
    joints = np.array([0, 1, 2, 4])
    keys = np.array([3, 40, 41, 90, 160, 199])
    tracker = KeyedError(joints)
    got: dict[int, float] = {}

    def take(out):
        for s, e in zip(*out):
            assert s not in got, "a frame's error is given once"
            got[int(s)] = float(e)

    for k in keys[:keys_first]:  # the first keys may come before their frames (committed before the model)
        take(tracker.key(k, positions[k]))
    waiting = list(keys[keys_first:])
    for start in range(0, 200, 17):  # batches of frames, each followed by the keys it reaches
        seq = np.arange(start, min(start + 17, 200))
        take(tracker.frames(seq, positions[seq]))
        while waiting and waiting[0] <= seq[-1]:
            take(tracker.key(waiting[0], positions[waiting[0]]))
            waiting.pop(0)
        assert sum(len(w[0]) for w in tracker._waiting) <= 17 + 70  # only the frames since the last key are held
    assert sorted(got) == list(range(200))
    np.testing.assert_allclose([got[f] for f in range(200)], rebuilt_error(positions, keys, joints), atol=1e-12)
    assert max(got[k] for k in keys) == 0.0


def test_frames_after_the_last_key_wait_for_the_next():
    tracker = KeyedError(np.arange(2))
    seq, error = tracker.frames(np.arange(5), np.zeros((5, 2, 3)))
    assert len(seq) == 0
    seq, error = tracker.key(2, np.ones((2, 3)))
    assert seq.tolist() == [0, 1, 2] and np.allclose(error, [np.sqrt(3), np.sqrt(3), np.sqrt(3)])
    assert tracker.frames(np.arange(5, 7), np.zeros((2, 2, 3)))[0].size == 0  # 3..6 wait for a key


def test_each_selector_has_its_plot():
    from stream.live.selector import LIVE_SELECTORS

    assert set(SIGNALS) == set(LIVE_SELECTORS)
    assert "cosine score" in SIGNALS["thesis"].title and SIGNALS["thesis"].entity == "score"
    assert "reconstruction error" in SIGNALS["error"].title and ", cm" in SIGNALS["error"].title


@pytest.mark.slow
def test_the_thesis_rules_recording_plots_its_cosine_score_and_its_blueprint_says_so(tmp_path):
    from screenshots import performance
    from test_viewer import column, read_rrd

    from replay.data import DEMO_CLIP

    path = tmp_path / "thesis.rrd"
    performance(DEMO_CLIP, path, speed=0, selector="thesis")
    data = read_rrd(path)
    assert "/performer/series/error" not in data and "/performer/series/price" not in data
    scores = [v[0] for v in column(data["/performer/series/score"], "Scalars:scalars")]
    assert len(scores) > 400 and -1.0 <= min(scores) < 0 < max(scores) <= 1.0
    assert titles(path) == [SIGNALS["thesis"].title]  # the layout the sink sent names this selector's signal


def titles(path, which: int = -1) -> list[str]:
    """The selection plot's titles in a layout (blueprint) a recording holds: the last by default."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    names = []
    for chunk in reader.stream(store=reader.blueprints()[which]):
        batch = chunk.to_record_batch()
        names += [v for c in batch.schema.names if "name" in c.lower() for v in batch.column(c).to_pylist()]
    return [n[0] for n in names if n and isinstance(n[0], str) and n[0].startswith("selection")]


@pytest.mark.slow
def test_every_layout_of_a_thesis_demo_titles_its_plot_so_the_first_too(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from rerun.chunk import RrdReader

    path = tmp_path / "demo.rrd"
    kfm = str(Path(sys.executable).parent / "kfm")
    args = [kfm, "demo", "--selector", "thesis", "--speed", "0", "--rerun", "save", str(path)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    layouts = len(RrdReader(str(path)).blueprints())
    assert layouts >= 2  # the one the recording opened with, and the sink's
    assert all(titles(path, k) == [SIGNALS["thesis"].title] for k in range(layouts))
