"""The pose space framed on any performance: its coordinates are centred and scaled to the newest
frames' spread (followed smoothly across refits), outliers held on the box's faces, and in a real
headless viewer its drawn points spread over most of the panel on a walk, a dance and a long clip
with many clusters; the same measure fails the earlier framing (the model's raw coordinates and
Rerun's own camera)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import DATA
from test_viewer import needs_vulkan

from replay.data import DEMO_CLIP
from stream.view.figures import POSE_BOX, in_box, pose_frame

#: A view is framed when its drawn points spread over at least this share of it (screenshots.coverage).
FRAMED = 1 / 3


def test_the_newest_frames_fill_the_box_and_outliers_stay_on_its_faces():
    rng = np.random.default_rng(0)
    old = rng.normal(size=(450, 3)) * 50.0  # projected by an earlier refit's basis
    new = rng.normal(size=(150, 3)) * [3.0, 1.0, 0.2] + [10.0, -4.0, 1.0]
    y = np.concatenate([old, new])
    box = pose_frame(y, None)
    inside = in_box(new, box)
    lo, hi = np.percentile(inside, [5, 95], axis=0)
    np.testing.assert_allclose(hi, POSE_BOX, rtol=1e-9)  # the newest frames span the box on every axis
    np.testing.assert_allclose(lo, -POSE_BOX, rtol=1e-9)
    assert np.all(np.abs(in_box(old, box)) <= 1.1 * POSE_BOX + 1e-12)  # the rest on its faces at most
    # a refit that rescales the basis tenfold moves the box a quarter of the way per update, not at once
    moved = pose_frame(y * 10.0, box)
    np.testing.assert_allclose(moved[1], box[1] + 0.25 * (10.0 * box[1] - box[1]))
    assert pose_frame(np.zeros((0, 3)), None)[1].tolist() == [1.0, 1.0, 1.0]


def _framed(clip: Path, clusters: int, frame: int, tmp_path: Path) -> float:
    from screenshots import coverage, performance, show, view_shot, viewer

    rrd = tmp_path / "performance.rrd"
    performance(clip, rrd, clusters=clusters, speed=16.0)
    with viewer() as client:
        show(client, rrd, frame)
        return coverage(view_shot(client, tmp_path, "pose space"))


CLIPS = {
    "walk": (DEMO_CLIP, 8, 300),  # the shipped clip: measured in a bare clone too
    "dance": (DATA / "bvh" / "bandai_1_dance-short_normal_001.bvh", 8, 900),
    "long, 16 clusters": (DATA / "bvh" / "cmu_13_29.bvh", 16, 3000),
}


@pytest.mark.slow
@needs_vulkan
@pytest.mark.parametrize("name", list(CLIPS))
def test_the_pose_space_fills_its_panel(name, tmp_path):
    clip, clusters, frame = CLIPS[name]
    if not clip.is_file():
        pytest.skip(f"{clip.name}: the shared set is not here")
    assert _framed(clip, clusters, frame, tmp_path) >= FRAMED


@pytest.mark.slow
@needs_vulkan
def test_the_earlier_framing_fails_the_measure(tmp_path, monkeypatch):
    import stream.view.layout as layout
    import stream.view.sink as sink

    clip = DATA / "bvh" / "bandai_1_dance-short_normal_001.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip.name}: the shared set is not here")
    monkeypatch.setattr(sink, "in_box", lambda y, box: y)  # the model's own coordinates
    monkeypatch.setattr(layout, "POSE_EYE", None)  # and Rerun's own camera
    monkeypatch.setattr(layout, "POSE_BOX", np.zeros(3))  # no box to frame
    assert _framed(clip, 8, 900, tmp_path) < FRAMED
