"""Property-based fuzzing: real files and wire messages, mutated; every outcome is a clean error or a
valid result (tests/fuzz/targets.py says what each means). Plus every crash input that ``make fuzz``
(coverage-guided, atheris) ever saved, replayed as a regression case."""

from __future__ import annotations

from pathlib import Path

import pytest
from fuzz.targets import SPLIT, TARGETS, seeds
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

CRASHES = Path(__file__).parent / "data" / "fuzz-crashes"

#: Tokens that broke readers and decoders before, or could: numbers of other scripts, non-finite and
#: huge values, structure words in the wrong place, the framing separator itself.
NASTY = [
    b"nan",
    b"inf",
    b"-inf",
    b"1e999",
    b"1e308",
    b"-0",
    b"\xc2\xb2",
    b"\xd9\xa1",
    b"1_0",
    b"99999999999",
    b"2147483648",
    b"-1",
    b"0",
    b"{",
    b"}",
    b"[",
    b"]",
    b"JOINT",
    b"End Site",
    b"ROOT x",
    b"CHANNELS 7",
    b"MOTION",
    b"Frames:",
    b"Frame Time:",
    b":hierarchy",
    b"begin",
    b"end",
    b"axis 0 0 0 XYZW",
    b"NaN",
    b"Infinity",
    b'"',
    b"\\",
    b"\x00",
    b"\xff",
    b"\n",
    b"\r\n",
    b" ",
    b"#",
    SPLIT,
    b"[" * 2000,
]


@st.composite
def mutated(draw, target: str) -> bytes:
    data = bytearray(draw(st.sampled_from(seeds(target))))
    for _ in range(draw(st.integers(1, 6))):
        if not data:
            break
        at = draw(st.integers(0, len(data) - 1))
        op = draw(st.sampled_from(["insert", "replace", "delete", "duplicate", "truncate", "flip"]))
        if op == "insert":
            data[at:at] = draw(st.sampled_from(NASTY) | st.binary(max_size=8))
        elif op == "replace":
            end = data.find(b" ", at + 1)
            end = len(data) if end < 0 else end
            data[at:end] = draw(st.sampled_from(NASTY))
        elif op == "delete":
            del data[at : at + draw(st.integers(1, 64))]
        elif op == "duplicate":
            end = data.find(b"\n", at + 1)
            end = len(data) if end < 0 else end + 1
            data[at:at] = data[at:end] * draw(st.integers(1, 50))
        elif op == "truncate":
            del data[at:]
        else:
            data[at] ^= 1 << draw(st.integers(0, 7))
    return bytes(data)


FUZZ = settings(
    max_examples=int(__import__("os").environ.get("KFM_FUZZ_EXAMPLES", 150)),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.mark.parametrize("target", list(TARGETS))
def test_the_seeds_are_valid_inputs(target):
    for seed in seeds(target):
        TARGETS[target](seed)


@FUZZ
@given(data=mutated("bvh"))
def test_mutated_bvh_files_give_a_clean_error_or_a_valid_motion(data):
    TARGETS["bvh"](data)


@FUZZ
@given(data=mutated("asfamc"))
def test_mutated_asf_and_amc_files_give_a_clean_error_or_a_valid_motion(data):
    TARGETS["asfamc"](data)


@FUZZ
@given(data=mutated("wire"))
def test_mutated_wire_messages_give_a_protocol_error_or_a_valid_message(data):
    TARGETS["wire"](data)


@FUZZ
@given(data=st.sampled_from(["natnet", "mvn", "rokoko", "neuron"]).flatmap(lambda t: mutated(t).map(lambda d: (t, d))))
def test_mutated_studio_datagrams_give_a_protocol_error_or_valid_messages(data):
    target, body = data
    TARGETS[target](body)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from([b"\0", b"\1"]), body=st.binary(max_size=600))
def test_random_bytes_on_the_wire_give_a_protocol_error(kind, body):
    TARGETS["wire"](kind + body)


@pytest.mark.parametrize(
    "path",
    sorted(p for p in CRASHES.glob("*/*") if p.is_file()) or [None],
    ids=lambda p: "none-saved" if p is None else f"{p.parent.name}/{p.name}",
)
def test_saved_fuzz_crashes_stay_fixed(path):
    if path is None:
        pytest.skip("no crash input saved yet (make fuzz saves them under tests/data/fuzz-crashes/)")
    TARGETS[path.parent.name](path.read_bytes())
