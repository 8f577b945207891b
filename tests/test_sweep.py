"""The live selectors at every delay bound on real clips: the clip and bounds where the error selector
once failed, in make test; every shared clip at every bound from 0.05 to 2 s by 0.05 (and the least), in
make test-slow (tests/sweep.py, which prints the same summary when run alone)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ALL_FILES, DATA, needs_shared
from sweep import sweep, sweep_clip

from replay import load_motion, wire
from stream.live.config import ProcessorConfig
from stream.live.events import KeyframeEvent
from stream.live.monitor import Monitor


@needs_shared
@pytest.mark.parametrize("bound", [0.15, 0.3, 0.65])
def test_the_clip_that_once_failed_keeps_every_bound_offline_and_live(bound):
    """bandai_1_bow (30 fps) at 0.15 and 0.3 s: 'keyframe left the ring before it was emitted', in kfm
    evaluate and in the monitor, which then dropped the stream's keys for the rest of the take."""
    path = DATA / "bvh" / "bandai_1_bow_normal_001.bvh"
    outcome = sweep_clip(str(path), "error", step=bound, top=bound)
    assert outcome.failures == () and outcome.runs == 2  # the bound and the least
    m = load_motion(path)
    monitor = Monitor(ProcessorConfig(max_latency=bound))
    header = wire.skeleton_header("bow", 1, m.skeleton, m.fps, m.unit, m.metres_per_unit)
    events = monitor.handle([(wire.decode_zmq(wire.encode_skeleton(header)), 0.0)]).events
    for k in range(m.n_frames):  # frame by frame, as a socket brings them
        frame = wire.FrameMessage("bow", 1, k, k / m.fps, header["skeleton_id"], m.positions[k].astype(np.float32))
        events += monitor.handle([(frame, 0.0)]).events
    events += monitor.handle([(wire.EndMessage("bow", 1, m.n_frames - 1), 0.0)]).events
    keys = [e for e in events if isinstance(e, KeyframeEvent)]
    assert monitor.counts.errors == 0 and keys[-1].seq == m.n_frames - 1
    assert max(e.latency_frames for e in keys) <= int(bound * m.fps + 1e-9)


@pytest.mark.slow
@needs_shared
def test_every_shared_clip_keeps_every_bound_with_each_live_selector():
    outcomes = sweep([str(p) for p in ALL_FILES], jobs=2)
    failures = [f for o in outcomes for f in o.failures]
    assert failures == []
    assert sum(o.runs for o in outcomes) == len(ALL_FILES) * 2 * 41 and len(outcomes) == 2 * len(ALL_FILES)
