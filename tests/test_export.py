"""kfm export: a keyed glTF that the Khronos validator passes and whose playback is kfm evaluate's
rotation-space reconstruction; bad keys are one line, exit 2, no file left behind."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CMU_AMC, DATA, HAVE_SHARED

from replay import load_motion
from replay.data import DEMO_CLIP
from replay.kinematics import forward_kinematics
from stream.evaluation.metrics import rotation_reconstruction_error
from stream.selection.selectors import optimal, uniform

KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or "kfm"
VALIDATOR = Path(__file__).with_name("gltf") / "validate.js"
HAVE_VALIDATOR = shutil.which("node") is not None and (VALIDATOR.parent / "node_modules" / "gltf-validator").is_dir()
# under CI these peers must be there (.ci/run installs them): a missing one fails instead of skipping
needs_validator = pytest.mark.skipif(
    not HAVE_VALIDATOR and not os.environ.get("CI"),
    reason="the Khronos glTF-Validator: node, and npm install in tests/gltf (.ci/run does)",
)


def kfm(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([KFM, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def read_glb(path: Path) -> tuple[dict, bytes]:
    """The JSON and BIN chunks of a .glb (the container, read here by the test, not by the project)."""
    data = path.read_bytes()
    magic, version, total = struct.unpack_from("<4sII", data)
    assert magic == b"glTF" and version == 2 and total == len(data)
    n, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    doc = json.loads(data[20 : 20 + n])
    m, kind = struct.unpack_from("<I4s", data, 20 + n)
    assert kind == b"BIN\0"
    return doc, data[28 + n : 28 + n + m]


def accessor(doc: dict, binary: bytes, k: int) -> np.ndarray:
    a = doc["accessors"][k]
    view = doc["bufferViews"][a["bufferView"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[a["type"]]
    assert a["componentType"] == 5126
    values = np.frombuffer(binary, dtype="<f4", count=a["count"] * width, offset=view["byteOffset"])
    return values.reshape(a["count"], width) if width > 1 else values


def play(doc: dict, binary: bytes, n_frames: int, fps: float) -> np.ndarray:
    """World positions (T, J, 3) of the joint nodes at every frame, by the glTF rules: LINEAR samplers
    (slerp for rotations, the shorter arc; held outside the keys), node = T * R * S, children in it."""
    nodes = doc["nodes"]
    parent = {c: j for j, n in enumerate(nodes) for c in n.get("children", [])}
    joints = [j for j, n in enumerate(nodes) if "mesh" not in n]
    t = np.arange(n_frames) / fps
    translation = np.array([nodes[j].get("translation", [0, 0, 0]) for j in joints], dtype=float)[None].repeat(
        n_frames, 0
    )
    rotation = np.tile([0.0, 0, 0, 1], (n_frames, len(joints), 1))
    index = {j: i for i, j in enumerate(joints)}
    for channel in doc["animations"][0]["channels"]:
        sampler = doc["animations"][0]["samplers"][channel["sampler"]]
        assert sampler["interpolation"] == "LINEAR"
        times = accessor(doc, binary, sampler["input"]).astype(float)
        values = accessor(doc, binary, sampler["output"]).astype(float)
        right = np.clip(np.searchsorted(times, t, side="right"), 1, len(times) - 1)
        a = np.clip((t - times[right - 1]) / np.maximum(times[right] - times[right - 1], 1e-12), 0, 1)
        a = np.where(t <= times[0], 0.0, a)
        v0, v1 = values[right - 1], values[right]
        if len(times) == 1:
            v0 = v1 = np.repeat(values, n_frames, 0)
        node = index[channel["target"]["node"]]
        if channel["target"]["path"] == "translation":
            translation[:, node] = (1 - a[:, None]) * v0 + a[:, None] * v1
        else:
            dot = np.einsum("ij,ij->i", v0, v1)
            v1 = np.where(dot[:, None] < 0, -v1, v1)
            theta = np.arccos(np.clip(np.abs(dot), -1, 1))
            small = theta < 1e-6
            sin = np.where(small, 1, np.sin(theta))
            w0 = np.where(small, 1 - a, np.sin((1 - a) * theta) / sin)
            w1 = np.where(small, a, np.sin(a * theta) / sin)
            q = w0[:, None] * v0 + w1[:, None] * v1
            rotation[:, node] = q / np.linalg.norm(q, axis=1, keepdims=True)
    parents = np.array([index[parent[j]] if j in parent else -1 for j in joints])
    positions, _ = forward_kinematics(parents, translation, rotation)
    return positions


@pytest.fixture(scope="module")
def walk():
    return load_motion(DEMO_CLIP)


@pytest.mark.parametrize("source", [DEMO_CLIP, CMU_AMC], ids=["bvh", "asfamc"])
def test_the_keyed_glb_plays_back_as_the_rotation_space_reconstruction(source, tmp_path):
    m = load_motion(source)
    joints = np.flatnonzero(~m.skeleton.end_site)
    keys = optimal(m.positions[:, joints], max(2, round(0.05 * m.n_frames)))
    out = tmp_path / "keys.glb"
    (tmp_path / "keys.json").write_text(
        json.dumps({"frames": m.n_frames, "keyframes": [{"index": int(k)} for k in keys]})
    )
    r = kfm("export", str(source), "-o", str(out), "--keys", str(tmp_path / "keys.json"), "--no-ends")
    assert r.returncode == 0, r.stderr
    doc, binary = read_glb(out)
    times = accessor(doc, binary, doc["animations"][0]["samplers"][0]["input"])
    np.testing.assert_allclose(times, keys / m.fps, rtol=1e-6)  # keys exactly at the key frames, nothing between
    played = play(doc, binary, m.n_frames, m.fps)
    names = [n["name"] for n in doc["nodes"] if "mesh" not in n]
    assert names == list(m.skeleton.names)
    rec = rotation_reconstruction_error(
        m.skeleton.parents, m.rotations, m.translations, m.positions, keys, m.height, joints
    )
    err = np.linalg.norm(played[:, joints] - m.positions[:, joints] * m.metres_per_unit, axis=2).mean()
    # the identity: the file's playback is mpjpe_rot's reconstruction (to float32 in the file)
    assert err == pytest.approx(rec.mpjpe * m.metres_per_unit, rel=1e-3, abs=1e-6)


def test_every_frame_reproduces_the_motion_and_the_keyed_file_is_small(walk, tmp_path):
    dense, keyed = tmp_path / "all.glb", tmp_path / "keys.glb"
    assert kfm("export", str(DEMO_CLIP), "-o", str(dense), "--all-frames").returncode == 0
    r = kfm("export", str(DEMO_CLIP), "-o", str(keyed), "--selector", "uniform", "--ratio", "0.05")
    assert r.returncode == 0 and "24 keys of 471 frames, uniform's keys" in r.stderr, r.stderr
    doc, binary = read_glb(dense)
    played = play(doc, binary, walk.n_frames, walk.fps)
    np.testing.assert_allclose(played, walk.positions * walk.metres_per_unit, atol=1e-5)  # float32 in the file
    doc, binary = read_glb(keyed)
    times = accessor(doc, binary, doc["animations"][0]["samplers"][0]["input"])
    np.testing.assert_allclose(times, uniform(walk.positions, 24) / walk.fps, rtol=1e-6)
    assert keyed.stat().st_size < dense.stat().st_size / 8


@needs_validator
def test_the_khronos_validator_reports_no_error_and_no_warning(tmp_path):
    files = []
    sources = [DEMO_CLIP, CMU_AMC] + (
        [DATA / "bvh" / "cmu_13_29.bvh", DATA / "bvh" / "lafan1_take.bvh"] if HAVE_SHARED else []
    )
    for k, source in enumerate(sources):
        for suffix, how in ((".glb", ["--ratio", "0.05"]), (".gltf", ["--all-frames"])):
            out = tmp_path / f"{k}{suffix}"
            r = kfm("export", str(source), "-o", str(out), *how)
            assert r.returncode == 0, r.stderr
            files.append(out)
    r = subprocess.run(["node", str(VALIDATOR), *map(str, files)], capture_output=True, text=True, timeout=120)
    reports = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(reports) == len(files)
    for report in reports:
        assert report["numErrors"] == 0 and report["numWarnings"] == 0, report
    assert r.returncode == 0


@pytest.mark.parametrize(
    "keys, reason",
    [
        (
            {"frames": 471, "keyframes": [{"index": 5}, {"index": 471}]},
            "keyframe 471 is outside the motion's 471 frames",
        ),
        ({"frames": 471, "keyframes": [{"index": 5}, {"index": 3}]}, "keyframe 3 is out of order"),
        ({"frames": 471, "keyframes": [{"index": 5}, {"index": 5}]}, "keyframe 5 is repeated"),
        ({"frames": 300, "keyframes": [{"index": 5}]}, "keyframes of a 300-frame motion; "),
        ({"other": 1}, "not keyframes from kfm extract, kfm evaluate or a .keys.jsonl recording"),
    ],
    ids=["outside", "unsorted", "duplicate", "another clip", "not keys"],
)
def test_bad_keys_are_one_line_exit_2_and_no_file(keys, reason, tmp_path):
    path = tmp_path / "keys.json"
    path.write_text(json.dumps(keys))
    out = tmp_path / "out.glb"
    r = kfm("export", str(DEMO_CLIP), "-o", str(out), "--keys", str(path))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and reason in r.stderr, r.stderr
    assert not out.exists() and not list(tmp_path.glob(".*partial"))


def test_an_unwritable_output_and_a_wrong_suffix_are_one_line(tmp_path):
    r = kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "missing" / "out.glb"), "--all-frames")
    assert r.returncode == 2 and r.stderr.startswith("kfm: error: ") and r.stderr.count("\n") == 1, r.stderr
    r = kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "out.fbx"), "--all-frames")
    assert r.returncode == 2 and "must end in .glb or .gltf" in r.stderr
    assert not list(tmp_path.iterdir())


def test_keys_from_a_recording_and_from_an_evaluation(walk, tmp_path):
    jsonl = tmp_path / "walk.keys.jsonl"
    jsonl.write_text("".join(json.dumps({"seq": s}) + "\n" for s in (0, 100, 470)))
    assert kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "a.glb"), "--keys", str(jsonl)).returncode == 0
    # a kfm listen capture: candidates and retractions among the keys (same frames, other kinds), no poses
    lines = [{"type": "candidate", "id": 0, "seq": 100}, {"seq": 0}, {"seq": 100, "candidate": 0}]
    lines += [{"type": "candidate", "id": 1, "seq": 200}, {"type": "retract", "id": 1, "seq": 200}, {"seq": 470}]
    jsonl.write_text("".join(json.dumps({"stream": "walk", **d}) + "\n" for d in lines))
    r = kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "a.glb"), "--keys", str(jsonl))
    assert r.returncode == 0 and "3 keys of 471 frames" in r.stderr, r.stderr
    jsonl.write_text(json.dumps({"type": "frame", "seq": 3}) + "\n")
    r = kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "a.glb"), "--keys", str(jsonl))
    assert r.returncode == 2 and "walk.keys.jsonl:1: not a keyframe event" in r.stderr, r.stderr
    evaluation = tmp_path / "eval.json"
    r = kfm("evaluate", str(DEMO_CLIP), "-k", "6", "--methods", "uniform", "--json", str(evaluation))
    assert r.returncode == 0, r.stderr
    r = kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "b.glb"), "--keys", str(evaluation), "--method", "uniform")
    assert r.returncode == 0 and "6 keys of 471 frames" in r.stderr, r.stderr
    r = kfm("export", str(DEMO_CLIP), "-o", str(tmp_path / "c.glb"), "--keys", str(evaluation), "--method", "greedy")
    assert r.returncode == 2 and "no keys of method 'greedy'" in r.stderr


ROOT = Path(__file__).resolve().parents[1]
#: Blender's Python: the bpy wheel in its own venv (make blender), since bpy pins numpy < 2
BLENDER_PYTHON = Path(os.environ.get("KFM_BLENDER_PYTHON", ROOT / ".venv-blender" / "bin" / "python"))
needs_blender = pytest.mark.skipif(
    not BLENDER_PYTHON.exists() and not os.environ.get("CI"),
    reason=f"Blender as a library (bpy) at {BLENDER_PYTHON}: make blender",
)


def blender(path: Path, fps: float, frames: int) -> dict:
    r = subprocess.run(
        [str(BLENDER_PYTHON), str(Path(__file__).with_name("blender_check.py")), str(path), str(fps), str(frames)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])  # the importer prints its own lines first


@needs_blender
@pytest.mark.slow
@pytest.mark.parametrize("source", [DEMO_CLIP, CMU_AMC], ids=["bvh", "asfamc"])
def test_blender_keys_exactly_the_key_frames_and_plays_the_rotation_space_error(source, tmp_path):
    m = load_motion(source)
    joints = np.flatnonzero(~m.skeleton.end_site)
    keys = optimal(m.positions[:, joints], max(2, round(0.05 * m.n_frames)))
    keyed, dense = tmp_path / "keys.glb", tmp_path / "all.glb"
    (tmp_path / "keys.json").write_text(
        json.dumps({"frames": m.n_frames, "keyframes": [{"index": int(k)} for k in keys]})
    )
    keys_file = str(tmp_path / "keys.json")
    assert kfm("export", str(source), "-o", str(keyed), "--keys", keys_file, "--no-ends").returncode == 0
    assert kfm("export", str(source), "-o", str(dense), "--all-frames").returncode == 0
    seen = blender(keyed, m.fps, m.n_frames)
    expected = np.round(keys / m.fps * seen["scene_fps"], 6)
    animated = [n for n in m.skeleton.names if n in seen["keys"]]
    assert len(animated) == int((~m.skeleton.end_site).sum())  # every joint with channels has an action
    for name in animated:  # keys exactly at the key frames, and nothing between
        np.testing.assert_allclose(seen["keys"][name], expected, atol=1e-4)
    order = [seen["names"].index(n) for n in m.skeleton.names]
    played = np.array(seen["positions"])[:, order]
    err = np.linalg.norm(played[:, joints] - m.positions[:, joints] * m.metres_per_unit, axis=2)
    rec = rotation_reconstruction_error(
        m.skeleton.parents, m.rotations, m.translations, m.positions, keys, m.height, joints
    )
    # Blender interpolates a quaternion's components linearly (then normalises), glTF and kfm evaluate
    # slerp: between keys 5% apart the two differ little (measured: 0.15% of the error on the demo clip)
    assert err.mean() == pytest.approx(rec.mpjpe * m.metres_per_unit, rel=0.01)
    full = blender(dense, m.fps, m.n_frames)
    played = np.array(full["positions"])[:, order]
    assert np.abs(played - m.positions * m.metres_per_unit).max() < 1e-5  # the dense file: the motion, float32
