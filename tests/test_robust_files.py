"""Malformed motion files: one MocapFormatError with file, line and reason; time and memory bounded by the file.

Each test is named after what it proves. The files are the embedded demo clip with one thing broken, or
small hand-written ASF/AMC text, so these run from a bare clone.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest

from replay import MocapFormatError, read_amc, read_bvh
from replay.data import DEMO_CLIP
from replay.formats.asfamc import parse_asf
from replay.formats.bvh import parse_bvh
from stream.selection.clustering import extract_keyframes

TINY_BVH = """HIERARCHY
ROOT a
{{
OFFSET 0 0 0
CHANNELS {root}
JOINT b
{{
OFFSET 0 1 0
CHANNELS 0
End Site
{{
OFFSET 0 1 0
}}
}}
}}
MOTION
Frames: {frames}
Frame Time: {frame_time}
{data}"""


def tiny_bvh(root="3 Xrotation Yrotation Zrotation", frames="1", frame_time="0.0083333", data="0 0 0\n") -> str:
    return TINY_BVH.format(root=root, frames=frames, frame_time=frame_time, data=data)


ASF = """# a small ASF: a root, a hip, a leg and a spine
:version 1.10
:name tiny
:units
  mass 1.0
  length {length}
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name hip
     direction 1 0 0
     length 2
     axis 0 0 0 {axis}
     dof rx ry rz
  end
  begin
     id 2
     name leg
     direction 0 -1 0
     length {leg}
     axis 0 0 0 XYZ
     dof rx
  end
  begin
     id 3
     name spine
     direction 0 1 0
     length 3
     axis 0 0 0 XYZ
     dof rx ry rz
  end
:hierarchy
  begin
    root hip spine
    hip leg
  end
"""


def asf_lines(length="0.45", axis="XYZ", leg="5") -> list[str]:
    return ASF.format(length=length, axis=axis, leg=leg).splitlines()


def amc_text(frames=3, frame_numbers=None, leg_value="10") -> str:
    out = [":FULLY-SPECIFIED", ":DEGREES"]
    for k, n in enumerate(frame_numbers or range(1, frames + 1)):
        out += [str(n), "root 0 10 0 0 0 0", "hip 0 0 5", f"leg {leg_value if k == 1 else '3'}", "spine 1 2 3"]
    return "\n".join(out) + "\n"


def error_of(call) -> MocapFormatError:
    with pytest.raises(MocapFormatError) as info:
        call()
    e = info.value
    assert "\n" not in str(e)
    return e


def test_zero_channel_file_declaring_30_million_frames_is_refused_in_bounded_time_and_memory():
    text = tiny_bvh(root="0", frames="30000000", data="")
    assert len(text.encode()) < 200
    tracemalloc.start()
    t0 = time.perf_counter()
    e = error_of(lambda: parse_bvh(text, "c0.bvh"))
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 0.5 and peak < 1 << 20, (elapsed, peak)
    assert e.line == 17 and "Frames says 30000000, the file has 0 frames" in e.reason


def test_frame_count_beyond_the_data_is_an_error_before_anything_is_allocated():
    tracemalloc.start()
    e = error_of(lambda: parse_bvh(tiny_bvh(frames="99999999999"), "big.bvh"))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 1 << 20 and "truncated: Frames says 99999999999, the file has 1 frames" in e.reason


def test_joints_without_channels_cannot_multiply_memory_beyond_the_file_size():
    # many end sites on one joint and one short value per frame: frames x joints would grow with size squared
    ends = "".join(f"End Site\n{{\nOFFSET 0 {k + 1} 0\n}}\n" for k in range(2000))
    text = (
        f"HIERARCHY\nROOT a\n{{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n{ends}}}\nMOTION\nFrames: 20000\n"
        f"Frame Time: 0.01\n" + "0\n" * 20000
    )
    e = error_of(lambda: parse_bvh(text, "ends.bvh"))
    assert "20000 frames of 2001 joints" in e.reason and "joint-frames per byte" in e.reason


def test_no_joint_with_channels_is_an_error():
    e = error_of(lambda: parse_bvh(tiny_bvh(root="0", frames="1", data="\n\n"), "c0.bvh"))
    assert "truncated" in e.reason or "no joint has channels" in e.reason
    e = error_of(lambda: parse_bvh(tiny_bvh(root="0", frames="0", data=""), "c0.bvh"))
    assert "no joint has channels" in e.reason


@pytest.mark.parametrize("where", ["channels", "frames"])
def test_superscript_digits_are_not_numbers(where):
    text = tiny_bvh(root="\u00b2") if where == "channels" else tiny_bvh(frames="\u00b2")
    e = error_of(lambda: parse_bvh(text, "sq.bvh"))
    assert e.line == (5 if where == "channels" else 17) and "'\u00b2'" in e.reason


@pytest.mark.parametrize("word", ["\u0661\u0662", "1_0", "nan", "inf", "1e999", "Infinity", "0x10"])
def test_offsets_are_ascii_decimal_and_finite(word):
    e = error_of(lambda: parse_bvh(tiny_bvh().replace("OFFSET 0 1 0", f"OFFSET {word} 1 0", 1), "o.bvh"))
    assert e.line == 8 and e.reason.startswith("OFFSET:")


@pytest.mark.parametrize("value", ["nan", "inf", "1e308", "-2e9"])
def test_channel_values_are_finite_and_bounded_with_their_line(value):
    e = error_of(lambda: parse_bvh(tiny_bvh(frames="2", data=f"0 0 0\n{value} 0 0\n"), "v.bvh"))
    assert e.line == 20 and value in e.reason


@pytest.mark.parametrize("frame_time", ["1e-320", "0", "-0.01", "100", "nan"])
def test_frame_time_gives_a_rate_within_bounds(frame_time):
    e = error_of(lambda: parse_bvh(tiny_bvh(frame_time=frame_time), "ft.bvh"))
    assert e.line == 18 and "Frame Time" in e.reason


def test_a_thousand_nested_joints_parse_without_recursion():
    n = 1000
    head = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
    body = "".join(f"JOINT j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n" for k in range(n))
    text = head + body + "End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * (n + 1)
    text += "MOTION\nFrames: 2\nFrame Time: 0.01\n" + ("0 " * (n + 3) + "\n") * 2
    m = parse_bvh(text, "deep.bvh")
    assert m.skeleton.n_joints == n + 2 and m.positions[0, -1, 1] == pytest.approx(n + 1)


def test_more_joints_than_the_limit_is_an_error():
    body = "".join(f"JOINT j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 0\n}}\n" for k in range(5000))
    e = error_of(lambda: parse_bvh(f"HIERARCHY\nROOT r\n{{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n{body}}}\n", "w.bvh"))
    assert "more than 4096 joints" in e.reason


def test_a_1200_bone_asf_chain_parses_without_recursion():
    lines = asf_lines()
    bones, hierarchy = [], []
    for k in range(1200):
        bones += ["begin", f"name c{k}", "direction 0 1 0", "length 1", "axis 0 0 0 XYZ", "dof rz", "end"]
        hierarchy.append(f"{'spine' if k == 0 else f'c{k - 1}'} c{k}")
    at = lines.index(":hierarchy")
    lines = lines[:at] + bones + lines[at:-1] + hierarchy + ["end"]
    asf = parse_asf(lines, "chain.asf")
    assert asf.skeleton.n_joints == 1 + 3 + 1200 + 2  # root, bones, end sites of leg and the chain's tip
    assert list(asf.skeleton.parents) == sorted(asf.skeleton.parents) or (np.diff(np.arange(10)) > 0).all()
    assert (asf.skeleton.parents < np.arange(asf.skeleton.n_joints)).all()


@pytest.mark.parametrize("length", ["0", "-1", "nan", "1e-9", "1e999"])
def test_asf_length_unit_is_positive_and_sane_with_its_line(length):
    e = error_of(lambda: parse_asf(asf_lines(length=length), "u.asf"))
    assert e.line == 6 and "length" in e.reason


@pytest.mark.parametrize("axis", ["XYZW", "QQQ", "XXY", "XY"])
def test_asf_axis_order_is_a_permutation_of_xyz(axis):
    e = error_of(lambda: parse_asf(asf_lines(axis=axis), "a.asf"))
    assert e.line == 19 and "permutation of XYZ" in e.reason


@pytest.mark.parametrize("leg", ["1e999", "nan", "-5"])
def test_asf_bone_values_are_finite_and_lengths_not_negative(leg):
    e = error_of(lambda: parse_asf(asf_lines(leg=leg), "l.asf"))
    assert e.line == 26


@pytest.mark.parametrize("direction", ["1e999 0 0", "nan 1 0", "0 \u00b2 0"])
def test_asf_direction_is_finite_ascii_numbers(direction):
    lines = asf_lines()
    lines[24] = f"     direction {direction}"
    e = error_of(lambda: parse_asf(lines, "d.asf"))
    assert e.line == 25 and e.reason.startswith("direction:")


def test_empty_asf_and_amc_are_reported_at_line_1(tmp_path):
    (tmp_path / "e.asf").write_text("")
    (tmp_path / "e.amc").write_text("")
    e = error_of(lambda: parse_asf([], str(tmp_path / "e.asf")))
    assert e.line == 1 and "empty" in e.reason
    (tmp_path / "t.asf").write_text(ASF.format(length="0.45", axis="XYZ", leg="5"))
    e = error_of(lambda: read_amc(tmp_path / "e.amc", tmp_path / "t.asf"))
    assert e.line == 1 and "empty" in e.reason


@pytest.fixture
def tiny_asf(tmp_path):
    path = tmp_path / "t.asf"
    path.write_text(ASF.format(length="0.45", axis="XYZ", leg="5"))
    return path


def test_tiny_asf_amc_reads(tmp_path, tiny_asf):
    (tmp_path / "ok.amc").write_text(amc_text())
    m = read_amc(tmp_path / "ok.amc", tiny_asf)
    assert m.n_frames == 3 and np.isfinite(m.positions).all()


@pytest.mark.parametrize("number", ["\u00b2", "99999999999999999999999", "1_0"])
@pytest.mark.parametrize("where", [1, 2])  # the last frame's: the regular-frames fast path once overflowed there
def test_amc_frame_numbers_are_ascii_digits_within_bounds(tmp_path, tiny_asf, number, where):
    numbers: list = [1, 2, 3]
    numbers[where] = number
    (tmp_path / "f.amc").write_text(amc_text(frame_numbers=numbers))
    e = error_of(lambda: read_amc(tmp_path / "f.amc", tiny_asf))
    assert (tmp_path / "f.amc").read_text().splitlines()[e.line - 1].strip() == number
    if number.isascii() and number.isdigit():
        assert e.reason == f"frame number {number[:24]!r} is out of range (at most 18 digits)"


@pytest.mark.parametrize("value", ["nan", "inf", "1e999", "2e9", "\u0661", "1_0"])
def test_amc_values_are_finite_ascii_numbers_with_their_line(tmp_path, tiny_asf, value):
    (tmp_path / "v.amc").write_text(amc_text(leg_value=value))
    e = error_of(lambda: read_amc(tmp_path / "v.amc", tiny_asf))
    assert e.line == 11 and "leg" in e.reason


def test_two_frame_clip_with_k_2_is_a_clean_error_or_a_result(tmp_path):
    m = parse_bvh(tiny_bvh(frames="2", data="0 0 0\n10 0 0\n"), "two.bvh")
    with pytest.raises(ValueError, match="give no lri features"):
        extract_keyframes(m, k=2)
    demo = read_bvh(DEMO_CLIP).frames(slice(0, 2))
    result = extract_keyframes(demo, k=2)
    assert list(result.indices) == [0, 1]


def test_a_repeated_joint_name_is_an_error_at_its_line():
    text = tiny_bvh().replace("JOINT b\n", "JOINT a\n", 1)
    e = error_of(lambda: parse_bvh(text, "dup.bvh"))
    assert e.line == 6 and e.reason == "joint name 'a' appears twice"


# -- byte-order marks: Notepad and .NET begin UTF-8 files with one, PowerShell writes UTF-16 -------------

BOMS = {"utf-8": b"\xef\xbb\xbf", "utf-16-le": b"\xff\xfe", "utf-16-be": b"\xfe\xff"}


def with_bom(source, target, codec: str):
    """``source``'s text written to ``target`` in ``codec``, behind that codec's byte-order mark."""
    target.write_bytes(BOMS[codec] + source.read_bytes().decode("latin-1").encode(codec))
    return target


@pytest.mark.parametrize("codec", list(BOMS))
def test_a_bvh_with_a_byte_order_mark_reads_as_without(tmp_path, codec):
    plain = read_bvh(DEMO_CLIP)
    m = read_bvh(with_bom(DEMO_CLIP, tmp_path / "bom.bvh", codec))
    assert m.skeleton.names == plain.skeleton.names and m.fps == plain.fps
    np.testing.assert_array_equal(m.positions, plain.positions)


@pytest.mark.parametrize("codec", list(BOMS))
@pytest.mark.parametrize("marked", ["asf", "amc", "both"])
def test_an_asf_and_amc_with_a_byte_order_mark_read_as_without(tmp_path, codec, marked):
    from tests.conftest import CMU_AMC, CMU_ASF

    plain = read_amc(CMU_AMC, CMU_ASF)
    asf = with_bom(CMU_ASF, tmp_path / "16.asf", codec) if marked != "amc" else CMU_ASF
    amc = with_bom(CMU_AMC, tmp_path / "16_15.amc", codec) if marked != "asf" else CMU_AMC
    m = read_amc(amc, asf)
    assert m.skeleton.names == plain.skeleton.names
    np.testing.assert_array_equal(m.positions, plain.positions)


def test_a_bom_is_taken_off_only_at_the_start(tmp_path):
    """A mark inside the file is a character like any other: the reader names it with its line."""
    text = DEMO_CLIP.read_text().replace("MOTION", "\ufeffMOTION", 1)
    (tmp_path / "inner.bvh").write_text(text, encoding="utf-8")
    e = error_of(lambda: read_bvh(tmp_path / "inner.bvh"))
    assert "\\ufeffMOTION" in e.reason and text.splitlines()[e.line - 1].startswith("\ufeffMOTION")


def test_a_bone_map_with_a_byte_order_mark_loads(tmp_path):
    from replay.bonemap import load_bone_map

    (tmp_path / "map.json").write_bytes(BOMS["utf-8"] + b'{"RootJoint": "Hips"}')
    assert load_bone_map(tmp_path / "map.json") == {"RootJoint": "Hips"}
