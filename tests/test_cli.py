"""The kfm command run as a user runs it: a subprocess, exit codes, output."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA, needs_shared

from replay import load_motion, read_bvh
from replay.data import DEMO_CLIP

KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or shutil.which("kfm")


def kfm(*args: str) -> subprocess.CompletedProcess:
    assert KFM, "the kfm console script is not installed (pip install -e .)"
    return subprocess.run([KFM, *map(str, args)], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("command", [[], ["info"], ["extract"]])
def test_help(command):
    r = kfm(*command, "--help")
    assert r.returncode == 0 and r.stdout.startswith("usage: kfm")
    if command:
        assert "--asf" in r.stdout and "--fps" in r.stdout


@needs_shared
def test_info_on_bvh_and_amc():
    r = kfm("info", DATA / "bvh" / "cmu_13_29.bvh")
    assert r.returncode == 0, r.stderr
    out = dict(line.split(None, 1) for line in r.stdout.splitlines())
    assert out["frames"] == "4593" and out["fps"] == "120" and out["duration"] == "38.267 s"
    assert out["units"].startswith("cmu (0.0564444 m per unit, guessed")
    assert out["joints"].startswith("38 (31 with channels, 7 end sites)")
    r = kfm("info", DATA / "asfamc" / "hdm05" / "HDM_dg_06-03_03_120.amc", "--fps", "60")
    assert r.returncode == 0, r.stderr
    assert "fps       60\n" in r.stdout and "guessed" not in r.stdout


def test_extract_by_default_gives_the_keys_that_rebuild_the_motion_best(tmp_path):
    from stream.selection.selectors import optimal

    r = kfm("extract", DEMO_CLIP, "--json", "-")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    m = load_motion(DEMO_CLIP)
    expected = optimal(m.positions[:, ~m.skeleton.end_site], round(0.05 * 471))  # 5% of the frames
    assert doc["method"] == "optimal" and [k["seq"] for k in doc["keyframes"]] == list(expected)
    r = kfm("extract", DEMO_CLIP, "--method", "stream", "-k", "3")  # a live method: its own count; an old name
    assert r.returncode == 0 and "error, 16 keys (its own count)" in r.stdout, r.stderr
    assert r.stderr.strip() == "kfm: note: method 'stream' is now called 'error', as kfm monitor --selector names it"


def test_extract_writes_json_and_key_poses(tmp_path):
    out, poses = tmp_path / "k.json", tmp_path / "poses.bvh"
    r = kfm("extract", DEMO_CLIP, "--method", "thesis-lri", "-k", "4", "--json", out, "--poses-bvh", poses)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert {"method", "file", "frames", "fps", "features", "k", "pca_dims", "keyframes"} <= set(doc)
    assert doc["frames"] == 471 and doc["fps"] == 120 and doc["k"] == 4 and doc["features"] == "lri"
    keys = doc["keyframes"]
    assert len(keys) == 4 and all({"seq", "time", "cluster", "cluster_size"} <= set(k) for k in keys)
    idx = [k["seq"] for k in keys]
    assert idx == sorted(idx)
    # the printed table has the same rows
    rows = [line.split() for line in r.stdout.splitlines()[2:]]
    assert [int(row[0]) for row in rows] == idx
    assert f"PCA {doc['pca_dims']} dims" in r.stdout
    # the key poses load back in our reader and reproduce the poses
    motion, back = load_motion(DEMO_CLIP), read_bvh(poses)
    assert back.skeleton.names == motion.skeleton.names and back.n_frames == 4
    np.testing.assert_allclose(back.positions, motion.positions[idx], atol=1e-4 * motion.height)


@needs_shared
def test_extract_amc_with_cartesian_features(tmp_path):
    out = tmp_path / "k.json"
    folder = DATA / "asfamc" / "cmu_135"
    r = kfm(
        "extract",
        folder / "135_06-martialArts.amc",
        "--method",
        "thesis-cartesian",
        "-k",
        "3",
        "--json",
        out,
        "--asf",
        folder / "135-martialArts.asf",
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["features"] == "cartesian" and doc["frames"] == 3261 and len(doc["keyframes"]) == 3


def _one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kfm: error: "), r.stderr
    return lines[0]


@needs_shared
def test_bad_file_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.bvh"
    text = (DATA / "bvh" / "bandai_1_bow_normal_001.bvh").read_text().splitlines()
    text[140] = text[140].replace(" ", " oops ", 1).replace("\t", "\toops\t", 1)
    bad.write_text("\n".join(text) + "\n")
    line = _one_line_error(kfm("extract", bad))
    assert f"{bad}:141:" in line
    assert f"{tmp_path / 'none.bvh'}: no such file" in _one_line_error(kfm("info", tmp_path / "none.bvh"))
    (tmp_path / "x.amc").write_text("1\n")
    assert "no .asf skeleton" in _one_line_error(kfm("info", tmp_path / "x.amc"))
    assert "-k 900 is more than its 471 frames" in _one_line_error(kfm("extract", DEMO_CLIP, "-k", "900"))
    (tmp_path / "notes.txt").write_text("hello\n")
    assert "unknown motion format '.txt'" in _one_line_error(kfm("info", tmp_path / "notes.txt"))


def test_argument_errors_exit_2():
    r = kfm("extract", DEMO_CLIP, "--features", "angles")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_every_command_spells_and_describes_the_shared_flags_alike():
    # one vocabulary: a flag that several commands take means the same in each, and says so in the
    # same words (defaults aside); only the direction of the transports differs (replay sends, or serves
    # NatNet on a port; monitor listens, or asks a NatNet server)
    import argparse
    import re

    from stream.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    flags: dict[str, list] = {}
    for command, parser in sub.choices.items():
        for action in parser._actions:
            if action.option_strings and action.help != argparse.SUPPRESS:
                for flag in action.option_strings:
                    flags.setdefault(flag, []).append((command, action))
    same_words = ["-k", "--ratio", "--asf", "--fps", "--max-latency", "--key-error", "--seed", "--selector"]
    same_words += ["--clusters", "--commit", "--out", "--jobs", "--scheduler", "--force", "--speed"]
    shared = {flag: rows for flag, rows in flags.items() if len(rows) > 1 and flag not in ("-h", "--help")}
    assert set(same_words) <= set(shared)
    for flag, rows in shared.items():
        if flag not in ("--osc", "--vmc", "--natnet", "--mvn", "--rokoko", "--neuron"):
            assert len({a.metavar for _, a in rows}) == 1, (flag, [(c, a.metavar) for c, a in rows])
        if flag in same_words:
            texts = {re.sub(r"\s*\(default[^)]*\)", "", a.help) for _, a in rows}
            assert len(texts) == 1, (flag, texts)
    for command in sub.choices:  # and each --help runs
        r = kfm(command, "--help")
        assert r.returncode == 0 and r.stdout.startswith(f"usage: kfm {command}")


# -- a newcomer's second hour -----------------------------------------------------------------------


def test_the_demo_refuses_a_bound_it_cannot_keep_at_once_naming_the_least():
    """Before: kfm demo --max-latency 0.001 ran 65 s and said '0 keyframes; ... no_skeleton 471', exit 0."""
    import time

    t0 = time.monotonic()
    r = kfm("demo", "--max-latency", "0.001", "--rerun", "none")
    assert r.returncode == 2 and time.monotonic() - t0 < 30
    assert r.stderr.strip() == (
        "kfm: error: cmu_16_15_mb75.bvh: --max-latency 0.001 s is shorter than the error selector can keep at "
        "120 Hz: the least is 0.009 s (1 frame)"
    )
    assert "--max-latency" in kfm("demo", "--help").stdout  # and it says it takes the flag


def test_help_says_what_it_means():
    r = kfm("extract", "--help")
    assert "95% of" in r.stdout.replace("\n", " ") and "%%" not in r.stdout


def test_an_inch_files_height_is_in_words(tmp_path):
    """Before: '(the file is in in)'."""
    from dataclasses import replace

    from replay.formats.bvh import write_bvh

    m = load_motion(DEMO_CLIP)  # centimetres; the same walk in inches
    inches = replace(m.skeleton, offsets=m.skeleton.offsets / 2.54)
    m = replace(m, skeleton=inches, positions=m.positions / 2.54, translations=m.translations / 2.54, height=0.0)
    write_bvh(tmp_path / "inches.bvh", m)
    assert load_motion(tmp_path / "inches.bvh").unit == "in"
    r = kfm("evaluate", tmp_path / "inches.bvh", "-k", "4", "--methods", "uniform")
    assert r.returncode == 0, r.stderr
    assert "(the file is in inches)" in r.stdout and "is in in)" not in r.stdout


@pytest.mark.slow
def test_a_first_and_a_resumed_evaluation_print_their_clips_in_one_sorted_order(tmp_path):
    clips = tmp_path / "clips"
    clips.mkdir()
    m = load_motion(DEMO_CLIP)
    from replay.formats.bvh import write_bvh

    for name, part in (("c_last", slice(0, 200)), ("a_first", slice(100, 300)), ("b_mid", slice(200, 471))):
        write_bvh(clips / f"{name}.bvh", m.frames(part))
    out = tmp_path / "out"
    orders = []
    for _ in range(2):  # the second run reuses every result
        r = kfm("evaluate", clips, "-k", "4", "--methods", "uniform", "--out", out, "--jobs", "2")
        assert r.returncode == 0, r.stderr
        orders.append([line.split(":")[0] for line in r.stdout.splitlines() if ": " in line and " frames at " in line])
    assert orders[0] == orders[1] == sorted(orders[0]) and len(orders[0]) == 3


@pytest.mark.parametrize("command", ["monitor", "demo"])
@pytest.mark.parametrize("selector", ["error", "thesis"])
def test_every_processor_flags_default_is_the_command_lines_config(command, selector):
    """A default has one home: the flags left out give exactly stream.live.config.CLI_DEFAULTS (the
    library's defaults, candidates on), the selector's parameters its defaults, and each flag shown
    says its default as the config has it."""
    from dataclasses import replace

    from stream.cli import build_parser
    from stream.cli.common import processor_config
    from stream.live.config import CLI_DEFAULTS, ModelConfig, ProcessorConfig
    from stream.live.selector import params_of

    args = build_parser().parse_args([command, "--selector", selector])
    assert processor_config(args) == CLI_DEFAULTS.with_selector(selector)
    assert CLI_DEFAULTS.with_selector(selector).selector == params_of(selector)
    assert replace(CLI_DEFAULTS, candidates=None) == ProcessorConfig()  # the one difference, on purpose
    # and a flag given lands in its own nested config, nowhere else
    args = build_parser().parse_args([command, "--clusters", "5", "--refit", "3", "--no-candidates"])
    assert processor_config(args) == ProcessorConfig(model=ModelConfig(k=5, refit=3.0))
