"""The algorithm's outputs on the shipped clips, pinned: the same events, keys and numbers as the
golden files (``tests/golden.py``; ``make golden`` writes them anew, on purpose only).

Keys, frames, clusters and candidate ids must be exactly the same; numbers are compared to their
printed precision (1e-6, relative), since a BLAS kernel may round the last bit otherwise on another CPU.
"""

from __future__ import annotations

import json
import math

import golden
import pytest


def same(a, b, where: str = "") -> None:
    if isinstance(a, float) or isinstance(b, float):
        assert isinstance(a, (int, float)) and isinstance(b, (int, float)), where
        assert math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9), f"{where}: {a} != {b}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{where}: {len(a)} items != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


@pytest.fixture(scope="module")
def outputs() -> dict[str, str]:
    return golden.outputs()


def names():
    return sorted(p.name for p in golden.GOLDEN.glob("*") if p.suffix in (".json", ".jsonl"))


def test_every_golden_file_is_there():
    assert {
        "events-error.jsonl",
        "events-thesis.jsonl",
        "evaluate.json",
        "extract-walk-bvh-optimal.json",
        "extract-walk-bvh-thesis-lri.json",
        "extract-walk-amc-optimal.json",
        "extract-walk-amc-thesis-lri.json",
    } == set(names())


@pytest.mark.parametrize("name", names())
def test_the_code_gives_the_golden_output(outputs, name):
    expected = (golden.GOLDEN / name).read_text()
    got = outputs[name]
    if name.endswith(".jsonl"):
        a, b = [json.loads(x) for x in expected.splitlines()], [json.loads(x) for x in got.splitlines()]
    else:
        a, b = json.loads(expected), json.loads(got)
    same(b, a, name)  # on purpose: make golden writes them anew
