"""The online least-error keyer: exact without a delay bound, near it with one, the bound kept
exactly, batching-free; its candidates and their verdicts."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DATA, needs_shared, require_shared

from replay import load_motion
from stream import KeyframeProcessor, ProcessorConfig
from stream.live import recursion
from stream.live.candidates import CANDIDATE, CONFIRM, RETRACT, CandidateTracker
from stream.live.keyer import COMMIT_RULES, Keyer
from stream.live.selector import LIVE_SELECTORS, ErrorParams, ThesisParams, key_price, params_of
from stream.selection.selectors import optimal_path, total_squared_error, uniform


@pytest.fixture(scope="module")
def slash():
    require_shared()
    m = load_motion(DATA / "bvh" / "bandai_1_slash_normal_001.bvh")
    return m, m.positions[:, ~m.skeleton.end_site]


def run(p, key_cost, commit_after, max_span, cuts=None, stride=1, rule="open", charge=None, tracker=None):
    """Keys (and verdicts) of the samples every ``stride``-th frame of ``p``, pushed in ``cuts`` pieces."""
    charge = key_cost / 30.0 if charge is None else charge  # one key per second, as the selector prices it at 30 Hz
    k = Keyer(p.shape[1] * 3, key_cost, commit_after, max_span, charge, rule, tracker)
    seq = np.r_[np.arange(0, len(p), stride)]
    if seq[-1] != len(p) - 1:
        seq = np.r_[seq, len(p) - 1]
    x = p[seq].reshape(len(seq), -1)
    keys, verdicts = [], []
    for lo, hi in zip(*(cuts or ([0], [len(seq)]))):
        out = k.push(x[lo:hi], seq[lo:hi])
        keys += out.keys
        verdicts += out.verdicts
    out = k.flush()
    return keys + out.keys, verdicts + out.verdicts


@needs_shared
@pytest.mark.parametrize("rule", COMMIT_RULES)
def test_without_a_delay_bound_it_is_the_exact_optimum_for_its_count(slash, rule):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    keys = np.array([s for s, _ in run(p, lam, len(p), len(p) + 1, rule=rule)[0]])
    path = optimal_path(p, len(keys))
    assert 10 < len(keys) < 100 and keys[-1] == len(p) - 1
    # the Lagrangian solution is the exact optimum, for the count it reaches, of the key sets
    # that end at the last frame (the keyer's end of stream), up to float32 rounding in the table
    k = len(keys)
    assert total_squared_error(p, keys) == pytest.approx(path.cost_to_end[k], rel=1e-6)
    assert path.cost[k] <= path.cost_to_end[k]


@needs_shared
@pytest.mark.parametrize("rule,limit", [("open", 1.2), ("newest", 1.35)])
def test_a_delay_bound_costs_little_and_is_kept_exactly(slash, rule, limit):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps, 2)
    bound = 8  # frames: 0.27 s at 30 Hz, four samples
    keys_at = run(p, lam, bound, 4 * int(m.fps), stride=2, rule=rule)[0]
    keys = np.array([s for s, _ in keys_at])
    assert np.all(np.diff(keys) > 0) and keys[-1] == len(p) - 1
    assert np.all(keys[:-1] % 2 == 0)  # candidates: every second frame, and the last
    committed = [d - s for s, d in keys_at if d != len(p) - 1]
    assert committed and set(committed) == {bound}  # each at its deadline, none later
    k = len(keys)
    sse = total_squared_error(p, keys)
    assert sse <= limit**2 * optimal_path(p, k).cost[k]  # measured: open 1.14, newest 1.28 in RMSE
    assert sse < total_squared_error(p, uniform(p, k))


@needs_shared
@pytest.mark.parametrize("stride,rule", [(1, "open"), (2, "newest"), (3, "open")])
def test_batching_does_not_change_keys_or_verdicts(slash, stride, rule):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    n = len(np.arange(0, len(p), stride)) + 1

    def tracked(cuts=None):
        return run(p, lam, 6, 60, cuts, stride, rule, tracker=CandidateTracker(2, 2 * stride))

    whole = tracked()
    cuts = np.sort(np.random.default_rng(0).choice(np.arange(1, n - 1), 40, replace=False))
    parts = tracked((np.r_[0, cuts], np.r_[cuts, n]))
    ones = tracked((np.arange(n), np.arange(1, n + 1)))
    assert whole == parts == ones and len(whole[0]) > 10 and len(whole[1]) > len(whole[0])


@needs_shared
def test_every_committed_key_is_a_confirmed_candidate(slash):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    keys, verdicts = run(p, lam, 6, 120, tracker=CandidateTracker(2, 2))
    announced, settled = {}, set()
    for v in verdicts:
        if v.kind == CANDIDATE:
            assert v.id not in announced and v.id == len(announced)  # ids 0, 1, 2, ... once each
            assert v.at - v.seq >= 2 or v.at == v.seq + 6 or v.at == len(p) - 1  # announced after 2 frames
            announced[v.id] = v
        else:
            assert v.id in announced and v.id not in settled  # a verdict on a candidate that was sent
            settled.add(v.id)
            if v.kind == CONFIRM:
                assert v.moved == v.seq - announced[v.id].seq and abs(v.moved) <= 2 * 6
            else:
                assert v.kind == RETRACT
    assert settled == set(announced)  # every candidate has its verdict by the end
    confirms = [(v.seq, v.at) for v in verdicts if v.kind == CONFIRM]
    assert confirms == keys


def test_lost_frames_are_placed_by_seq():
    # a straight line at constant speed, every third frame lost: one segment is exact
    t = np.arange(0, 90, 3)
    x = np.stack([t * 1.0, t * 0.5, np.zeros_like(t, dtype=float)], axis=1)
    k = Keyer(3, key_cost=1.0, commit_after=20, max_span=200)
    out = k.push(x, t).keys + k.flush().keys
    assert [s for s, _ in out] == [0, 87]


def test_bad_parameters():
    with pytest.raises(ValueError, match="max_span > commit_after"):
        Keyer(3, 1.0, 10, 10)
    with pytest.raises(ValueError, match="key_cost"):
        Keyer(3, 0.0, 10, 20)
    with pytest.raises(ValueError, match="unknown commit rule 'late'"):
        Keyer(3, 1.0, 10, 20, rule="late")


@needs_shared
def test_processor_selectors(slash):
    m, p = slash
    events = {}
    for selector in ("error", "thesis"):
        c = ProcessorConfig(selector=params_of(selector))
        proc = KeyframeProcessor(m.skeleton, m.fps, config=c)
        events[selector] = proc.learn_many(m.positions) + proc.flush()
        for e in events[selector]:
            assert e.segment_start <= e.seq <= e.segment_end
            assert 0 <= e.latency_frames <= int(c.max_latency * m.fps)
    keys = np.array([e.seq for e in events["error"]])
    assert total_squared_error(p, keys) < 1.1**2 * optimal_path(p, len(keys)).cost[len(keys)]
    thesis = np.unique([e.seq for e in events["thesis"]])
    assert total_squared_error(p, thesis) > 1.5**2 * optimal_path(p, len(thesis)).cost[len(thesis)]
    with pytest.raises(ValueError, match="unknown selector 'best'; expected one of error, thesis"):
        params_of("best")
    with pytest.raises(ValueError, match="selector: a selector's parameters"):
        ProcessorConfig(selector="thesis")  # type: ignore[arg-type]  # a name is not its parameters


def test_each_selector_owns_its_parameters():
    error = ProcessorConfig(selector=ErrorParams(key_error=0.02))
    assert error.kind is LIVE_SELECTORS["error"] and error.selector.name == "error"
    thesis = ProcessorConfig(selector=ThesisParams(persist=5))
    assert thesis.kind is LIVE_SELECTORS["thesis"] and ProcessorConfig().selector == params_of("error")
    # another selector gets its own defaults; the same one keeps what it was given
    assert error.with_selector("thesis").selector == ThesisParams()
    assert error.with_selector("thesis").with_selector("error").selector == ErrorParams()
    assert error.with_selector("error") is error and thesis.with_selector("thesis").selector.persist == 5
    with pytest.raises(ValueError, match="unknown selector 'best'"):
        error.with_selector("best")
    with pytest.raises(ValueError, match="unknown commit rule 'late'"):
        ErrorParams(commit_rule="late")
    with pytest.raises(ValueError, match="max_span must be longer than max_latency"):
        ProcessorConfig(max_latency=5.0)
    with pytest.raises(ValueError, match="persist must be positive"):
        ThesisParams(persist=0)


@needs_shared
def test_a_long_gap_does_not_stall_it(slash):
    m, p = slash
    lam = key_price(p.shape[1], 0.01, m.height, m.fps)
    seq = np.r_[np.arange(0, 150), np.arange(300, len(p))]  # 5 s of frames lost
    k = Keyer(p.shape[1] * 3, lam, 15, 60, lam / 30.0)
    out = k.push(p[seq].reshape(len(seq), -1), seq).keys + k.flush().keys
    keys = np.array([s for s, _ in out])
    assert np.all(np.diff(keys) > 0) and set(keys) <= set(seq)
    assert (keys > 300).sum() > 5 and keys[-1] == len(p) - 1  # it goes on after the gap
    late = [d - s for s, d in out if s >= 300 and d != len(p) - 1]
    assert late and max(late) == 15  # away from the gap the bound holds exactly again


@pytest.mark.parametrize("compiled", [False, True] if recursion.AVAILABLE else [False])
def test_frames_lost_across_more_than_max_span_do_not_end_every_path(compiled):
    """The state the compiled loop's property test found in both loops: a gap longer than
    ``max_span`` left the previous sample, whose first key was due and not committed, as the only
    predecessor, so no path went on and the buffer overflowed. The path chosen after the previous
    sample reaches back further, and is live."""
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(179, 6)), axis=0)
    seq = np.cumsum(rng.choice([1, 1, 1, 2, 5], size=179))
    k = Keyer(6, 2.0, 2, 3, 1.0, compiled=compiled)
    keys = k.push(x, seq).keys + k.flush().keys
    assert len(keys) > 20 and keys == sorted(keys)
    assert all(0 <= decided - key <= 2 + 4 for key, decided in keys)  # the bound, plus the frames lost
