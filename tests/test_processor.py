"""The live processor in-process: what its model updates promise, bounded state, batching."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DATA, needs_shared, require_shared

from replay import load_motion
from replay.data import DEMO_CLIP
from stream import KeyframeProcessor, ProcessorConfig
from stream.live.config import CandidateConfig, ModelConfig
from stream.live.events import KeyframeEvent
from stream.live.model import ThreadFitter
from stream.live.observations import Labelled, Refitted
from stream.live.processor import SELECTORS
from stream.live.selector import ThesisParams, params_of


@pytest.fixture(scope="module")
def jumping():
    require_shared()
    return load_motion(DATA / "bvh" / "cmu_13_29.bvh")


@needs_shared
def test_refits_keep_signs_and_cluster_ids(jumping):
    m = jumping
    lri_probe = KeyframeProcessor(m.skeleton, m.fps).lri(m.positions[::40])
    p = KeyframeProcessor(m.skeleton, m.fps, watched=True)
    history = []  # (components, labels of the probe) after each refit: the model from then on
    for k in range(0, m.n_frames, 60):  # in runs shorter than a hand-over: each refit seen with its model
        p.learn_many(m.positions[k : k + 60])
        if any(isinstance(o, Refitted) for o in p.observed()):
            history.append((p.state.components.copy(), p.state.assign(p.state.project(lri_probe))))
    assert p.refits == len(history) >= 15
    agree = []
    for (old_comps, old_labels), (comps, labels) in zip(history, history[1:]):
        n = min(len(old_comps), len(comps))
        # each component keeps the sign it had: no flips between partial fits
        assert np.all(np.einsum("ij,ij->i", old_comps[:n], comps[:n]) >= 0)
        agree.append(np.mean(old_labels == labels))
    # carried centres (no random reassignment) keep ids: frames from the whole clip, most of it not
    # learnt yet, mostly keep their cluster over a refit (measured: median 0.83, least 0.61; unrelated
    # ids would agree on about 1 in k = 8)
    assert np.median(agree) >= 0.75 and min(agree) >= 0.5


@needs_shared
def test_state_is_bounded(jumping):
    m = jumping
    p = KeyframeProcessor(m.skeleton, m.fps)
    sizes = []
    for _ in range(3):  # the file three times over: 13,779 frames
        p.learn_many(m.positions, seq=np.arange(p.last_seq + 1, p.last_seq + 1 + m.n_frames))
        sizes.append(p.held_bytes())
    assert sizes[0] == sizes[1] == sizes[2]
    assert p.frames == 3 * m.n_frames and 1 <= p.pca_dims <= 24


@needs_shared
@pytest.mark.parametrize("selector", SELECTORS)
@pytest.mark.parametrize("bound", [0.25, 1.0])
def test_events_do_not_depend_on_batching(jumping, selector, bound):
    # keyframes, candidates and their verdicts alike: one call, or 41 uneven pieces
    m = jumping.frames(slice(0, 1500))
    config = ProcessorConfig(selector=params_of(selector), max_latency=bound, candidates=CandidateConfig())
    whole = KeyframeProcessor(m.skeleton, m.fps, "s", config)
    a = whole.learn_many(m.positions) + whole.flush()
    assert {type(e).__name__ for e in a} >= {"KeyframeEvent", "CandidateEvent"}
    parts = KeyframeProcessor(m.skeleton, m.fps, "s", config)
    b = []
    rng = np.random.default_rng(1)
    cuts = np.sort(rng.choice(np.arange(1, m.n_frames), 40, replace=False))
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, m.n_frames]):
        b += parts.learn_many(m.positions[lo:hi])
    b += parts.flush()
    strip = lambda es: [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in es]  # noqa: E731
    assert strip(a) == strip(b) and len(a) > 10


@needs_shared
def test_short_streams_and_bad_input(jumping):
    m = jumping
    p = KeyframeProcessor(m.skeleton, m.fps)
    assert p.learn_many(m.positions[:20]) == []  # still warming up
    events = p.flush()  # a stream shorter than the warm-up still gets its keyframes
    assert events and all(0 <= e.seq < 20 for e in events)
    with pytest.raises(ValueError, match="increasing seq"):
        p.learn_many(m.positions[:2], seq=[5, 5])
    with pytest.raises(ValueError, match="must be positive"):
        ProcessorConfig(model=ModelConfig(refit=0))
    with pytest.raises(ValueError, match="variance"):
        ProcessorConfig(model=ModelConfig(variance=1.5))


class SlowFitter(ThreadFitter):
    """Fits on the worker thread, each taking at least ``seconds``: slower than any hand-over."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds

    def submit(self, fit):
        import time

        def slow():
            time.sleep(self.seconds)
            return fit()

        return super().submit(slow)


def labelled(processor, positions):
    """Every frame's label as it was labelled, and the events, fed frame by frame."""
    labels, events = [], []
    for frame in positions:
        events += processor.learn_one(frame)
        for o in processor.observed():
            if isinstance(o, Labelled):
                labels.extend(zip(o.seq.tolist(), o.labels.tolist()))
            elif isinstance(o, Refitted):
                labels.append(("refit", o.seq))
    return labels, events + processor.flush()


@needs_shared
@pytest.mark.slow
def test_the_hand_over_frame_is_fixed_whatever_the_fit_takes(jumping):
    # a refit's model takes effect at the refit frame plus a fixed delay, so a fit on a worker thread,
    # or one slower than that delay (the processor then waits for it there), labels every frame alike
    m = jumping.frames(slice(0, 1400))
    config = ProcessorConfig(selector=ThesisParams(), candidates=CandidateConfig())
    inline = KeyframeProcessor(m.skeleton, m.fps, "s", config, watched=True)
    a = labelled(inline, m.positions)
    threaded = KeyframeProcessor(m.skeleton, m.fps, "s", config, fitter=ThreadFitter(), watched=True)
    b = labelled(threaded, m.positions)
    slow = KeyframeProcessor(m.skeleton, m.fps, "s", config, fitter=SlowFitter(0.4), watched=True)
    c = labelled(slow, m.positions)
    strip = lambda es: [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in es]  # noqa: E731
    assert a[0] == b[0] == c[0] and strip(a[1]) == strip(b[1]) == strip(c[1])
    refits = [seq for kind, seq in a[0] if kind == "refit"]
    assert len(refits) >= 5 and refits[1] == 60 + 240 + inline.handover - 1  # warm-up, a refit, its hand-over
    assert inline.handover == 30 and inline.fit_waits == 0  # inline fits are done before their hand-over
    assert slow.fit_waits == len(refits) - 1 and slow.fit_wait_s > 0.2 * slow.fit_waits  # it waited, counted
    assert sum(isinstance(e, KeyframeEvent) for e in a[1]) > 10


class CountingFitter(ThreadFitter):
    """A worker-thread fitter that counts the fits handed to it."""

    def __init__(self) -> None:
        super().__init__()
        self.fits = 0

    def submit(self, fit):
        self.fits += 1
        return super().submit(fit)


def test_a_fit_whose_hand_over_is_in_hand_runs_in_the_callers_thread():
    """Fed in one call, the processor would wait for every refit within it: it fits them itself and
    gives the worker none; fed frame by frame, every refit after the first goes to the worker; the
    events are the same."""
    m = load_motion(DEMO_CLIP)
    config = ProcessorConfig(candidates=CandidateConfig())
    whole = KeyframeProcessor(m.skeleton, m.fps, "s", config, fitter=CountingFitter())
    a = whole.learn_many(m.positions) + whole.flush()
    paced = KeyframeProcessor(m.skeleton, m.fps, "s", config, fitter=CountingFitter())
    b = [e for frame in m.positions for e in paced.learn_one(frame)] + paced.flush()
    strip = lambda es: [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in es]  # noqa: E731
    assert strip(a) == strip(b) and len(a) > 5
    assert whole.refits == paced.refits >= 2
    assert whole.fitter.fits == 0 and paced.fitter.fits == paced.refits - 1  # the first fit is needed at once


def blas() -> set[int]:
    """The thread counts of the BLAS libraries loaded in this process."""
    from threadpoolctl import threadpool_info

    return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}


def test_threads_that_learn_at_once_share_the_one_thread_limit():
    """The first in sets BLAS to one thread (even in a warmed-up process, where another library's limits
    may have undone warm_up's), the last out restores it, whichever leaves first."""
    from stream.live import model
    from stream.live.model import one_thread

    before = blas()
    a, b = one_thread(), one_thread()
    a.__enter__()
    b.__enter__()
    assert blas() == {1}
    a.__exit__(None, None, None)
    assert blas() == {1}  # b still learns
    b.__exit__(None, None, None)
    assert blas() == ({1} if model._Limit.whole_process else before)  # a warmed-up process keeps one thread


def test_a_refit_limits_blas_even_after_another_library_undid_the_warm_up():
    """warm_up sets one BLAS thread for the process; a library that restores its own limits later
    can undo that (a scikit-learn fit in one thread while another warms up): a refit still runs on one."""
    from threadpoolctl import ThreadpoolController

    from stream.live import model

    model.warm_up()
    ThreadpoolController().limit(limits=2)  # undone, and not restored
    assert blas() == {2}
    with model.one_thread():
        assert blas() == {1}
    assert blas() == {1}  # and the process is left as warm_up set it
