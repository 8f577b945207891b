"""`kfm evaluate`: every method against the optimum, the JSON, the figure, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import CMU_AMC, DATA, needs_shared

from replay import load_motion
from stream.evaluation.evaluate import METHODS, STREAM_METHODS, evaluate_motion, summarize
from stream.evaluation.metrics import reconstruction_error
from stream.evaluation.results import ClipResult, MethodResult, Stat

FIELDS = {"keys", "mpjpe", "mpjpe_pct", "rmse", "max_frame_error", "coverage_pct", "ratio_to_optimal", "mpjpe_rot_pct"}


def kfm(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "stream.cli", *map(str, args)], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def walk():
    return load_motion(CMU_AMC)


def test_every_method_against_the_optimum(walk):
    r = evaluate_motion(walk, k=6, curve_ratios=(0.05,))
    assert r.frames == 471 and r.k == 6 and set(r.methods) == set(METHODS)
    for name, m in r.methods.items():
        assert FIELDS <= set(m.to_json()) and m.ok, name
        assert m.ratio_to_optimal >= 1 - 1e-5, name  # nothing beats the exact optimum with as many keys
        if name not in STREAM_METHODS:
            assert m.keys == 6 == len(m.frames)
    assert r.methods["optimal"].ratio_to_optimal == pytest.approx(1.0, abs=1e-5)
    s = r.methods["error"]
    assert s.uniform_rmse > s.rmse >= s.optimal_rmse * (1 - 1e-5)  # the live selector earns its place
    assert s.ratio_to_optimal < 1.25
    assert set(r.curve["0.05"]) == set(METHODS) - set(STREAM_METHODS)
    assert r.curve["0.05"]["optimal"].keys == round(0.05 * 471)
    # the typed result reads back from its JSON unchanged
    assert ClipResult.from_json(json.loads(json.dumps(r.to_json()))) == r


def test_summary_medians_and_means():
    clips = [
        ClipResult(
            file="",
            frames=10,
            fps=10,
            unit="cm",
            height=1.0,
            k=k,
            methods={"uniform": MethodResult(keys=k, mpjpe_pct=e, coverage_pct=1.0, ratio_to_optimal=r)},
        )
        for k, e, r in [(2, 1.0, 1.5), (4, 2.0, 2.0), (6, 6.0, 1.0)]
    ]
    s = summarize(clips)["uniform"]
    assert s.clips == 3 and s.beats_uniform is None
    assert s.stats["mpjpe_pct"] == Stat(median=2.0, mean=3.0, p90=5.2)
    assert s.stats["ratio_to_optimal"] == Stat(median=1.5, mean=1.5, p90=1.9)
    assert s.stats["keys"].median == 4.0
    assert s.stats["mpjpe_rot_pct"] == Stat(None, None, None)  # no clip has it


@pytest.mark.slow
@needs_shared
def test_cli_folder_bad_file_json_and_plot(tmp_path):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out, png = tmp_path / "eval.json", tmp_path / "eval.png"
    r = kfm(
        "evaluate",
        DATA / "asfamc" / "cmu_16",
        bad,
        DATA / "bvh" / "bandai_1_bow_normal_001.bvh",
        "--ratio",
        "0.05",
        "--methods",
        "uniform,greedy",
        "stream",  # the earlier name of error: taken, said once
        "--json",
        out,
        "--plot",
        png,
    )
    assert r.returncode == 2, r.stderr
    errors = [line for line in r.stderr.splitlines() if "broken.bvh" in line]
    assert len(errors) == 1 and errors[0].startswith("kfm: ")  # named, on one line; the others went on
    assert "kfm: note: method 'stream' is now called 'error'" in r.stderr
    assert "kfm evaluate: 3 clips: 2 computed, 0 reused, 1 failed" in r.stderr
    doc = json.loads(out.read_text())
    assert [c["file"].split("/")[-1] for c in doc["clips"]] == ["16_15.amc", "bandai_1_bow_normal_001.bvh"]
    assert doc["failed"][0]["file"].endswith("broken.bvh")
    for c in doc["clips"]:
        assert set(c["methods"]) == {"optimal", "uniform", "greedy", "error"}
        assert c["k"] == max(2, round(0.05 * c["frames"]))
        for m in c["methods"].values():
            assert FIELDS <= set(m)
    assert set(doc["summary"]) == {"optimal", "uniform", "greedy", "error"}
    assert doc["summary"]["error"]["beats_uniform"] == 2
    assert "summary over 2 clips" in r.stdout and "x optimum" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@needs_shared
@pytest.mark.parametrize(
    "args,message",
    [
        (["--methods", "best"], "--methods: unknown method 'best'; expected one of " + ", ".join(METHODS)),
        (["--ratio", "1.5"], "argument --ratio: expected a fraction in (0, 1], not '1.5' (see kfm evaluate --help)"),
        (["-k", "0"], "argument -k: expected a whole number of at least 1, not '0' (see kfm evaluate --help)"),
        (["--key-error", "0"], "argument --key-error: expected a positive number, not '0' (see kfm evaluate --help)"),
        (["-k", "3", "--ratio", "0.1"], "argument --ratio: not allowed with argument -k (see kfm evaluate --help)"),
    ],
)
def test_cli_bad_arguments_are_one_line_exit_2(args, message):
    r = kfm("evaluate", DATA / "bvh" / "bandai_1_bow_normal_001.bvh", *args)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [f"kfm: error: {message}"]


@needs_shared
def test_cli_k_beyond_a_clips_frames_fails_that_clip_with_one_line():
    clip = DATA / "bvh" / "bandai_1_bow_normal_001.bvh"
    r = kfm("evaluate", clip, "-k", "600")
    assert r.returncode == 2 and f"kfm: {clip}: -k 600 is more than its 138 frames" in r.stderr.splitlines()


def test_cli_empty_folder(tmp_path):
    r = kfm("evaluate", tmp_path)
    assert r.returncode == 2 and r.stderr.strip() == f"kfm: error: {tmp_path}: no .bvh or .amc files in this folder"


def test_nan_input_is_refused(walk):
    from stream import KeyframeProcessor

    p = KeyframeProcessor(walk.skeleton, walk.fps)
    x = walk.positions[:10].copy()
    x[3, 2, 1] = np.nan
    with pytest.raises(ValueError, match="nan or inf"):
        p.learn_many(x)


@needs_shared
def test_cli_json_to_stdout_is_the_json_alone():
    r = kfm("evaluate", DATA / "bvh" / "bandai_1_bow_normal_001.bvh", "-k", "4", "--methods", "uniform", "--json", "-")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    m = doc["clips"][0]["methods"]
    assert doc["k"] == 4 and m["uniform"]["frames"] == [0, 46, 91, 137] and m["optimal"]["ratio_to_optimal"] == 1.0


@needs_shared
def test_the_live_selector_earns_its_place_on_the_shared_clips():
    """The issue's bar on every shared clip up to 1200 frames (13 of 19; make eval runs all):
    at its own count it beats uniform sampling on most, its median RMSE is at most 1.25 times
    the optimum's, and no event comes later than max_latency."""
    from stream import KeyframeProcessor, ProcessorConfig
    from stream.selection.selectors import optimal_path, uniform

    files = sorted((DATA / "bvh").glob("*.bvh")) + sorted((DATA / "asfamc").glob("*/*.amc"))
    ratios, beats = [], 0
    for f in files:
        m = load_motion(f)
        if m.n_frames > 1200:
            continue
        config = ProcessorConfig()
        proc = KeyframeProcessor(m.skeleton, m.fps, config=config)
        events = proc.learn_many(m.positions) + proc.flush()
        assert max(e.latency_frames for e in events) <= round(config.max_latency * m.fps), f.name
        keys = np.array([e.seq for e in events])
        joints = ~m.skeleton.end_site
        body = m.positions[:, joints]
        rmse = lambda k: reconstruction_error(m.positions, k, m.height, joints).rmse  # noqa: E731
        opt = np.sqrt(optimal_path(body, len(keys)).cost[len(keys)] / body[..., 0].size)
        ratios.append(rmse(keys) / opt)
        beats += rmse(keys) < rmse(uniform(m.positions, len(keys)))
    assert len(ratios) == 13
    assert np.median(ratios) <= 1.25 and beats >= 11  # measured: median 1.03, 13 of 13


def test_a_clip_too_short_for_the_live_processor(walk, tmp_path):
    from stream.evaluation.report import clip_table, plot_curves, summary_table

    r = evaluate_motion(walk.frames(slice(0, 6)), k=2, curve_ratios=(0.5,))
    # the thesis rule needs a model (k frames at least); the error selector's keys need none
    assert r.methods["thesis"].to_json() == {"keys": 0, "error": "the live processor emitted no keyframes"}
    assert r.methods["error"].ok and r.methods["error"].frames[-1] == 5
    assert r.methods["uniform"].frames == (0, 5)
    assert "failed: the live processor emitted no keyframes" in clip_table("short", r)
    assert summarize([r])["thesis"].clips == 0 and "thesis" in summary_table(summarize([r]), 1)
    plot_curves([r], tmp_path / "curves.png")  # the failed live result is left out of the figure (was a KeyError)
    assert (tmp_path / "curves.png").stat().st_size > 10_000
