"""The golden outputs: what the algorithm gives on the clips the project ships, pinned in
``tests/data/golden/``. ``tests/test_golden.py`` compares every run with them; they change only on
purpose, by ``make golden`` (this script with ``--write``), and the diff then shows what changed.

- ``events-error.jsonl``, ``events-thesis.jsonl``: the demo clip's live events (keyframes,
  candidates, retractions) under each selector, fed frame by frame as a socket would, without
  ``latency_ms`` (wall time);
- ``extract-<clip>-<method>.json``: ``kfm extract --json`` on the shipped BVH and ASF/AMC walk,
  with the exact optimum and the thesis' rule;
- ``evaluate.json``: ``kfm evaluate --json`` on both shipped clips, every method but the slowest.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stream.live.config import CandidateConfig
from stream.live.selector import params_of

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "data" / "golden"
ROOT = HERE.parent
sys.path[:0] = [str(ROOT)]

CLIPS = {"walk-bvh": ROOT / "replay" / "data" / "cmu_16_15_mb75.bvh", "walk-amc": HERE / "data" / "cmu" / "16_15.amc"}
EXTRACT_METHODS = ("optimal", "thesis-lri")
EVALUATE_METHODS = ["optimal", "uniform", "greedy", "minimax", "thesis-lri", "thesis-cartesian", "error", "thesis"]


def events(selector: str) -> list[dict]:
    from replay import load_motion
    from stream.live.processor import KeyframeProcessor, ProcessorConfig

    m = load_motion(CLIPS["walk-bvh"])
    p = KeyframeProcessor(
        m.skeleton, m.fps, "walk", ProcessorConfig(selector=params_of(selector), candidates=CandidateConfig())
    )
    out = []
    for frame in m.positions:
        out += p.learn_one(frame)
    out += p.flush()
    return [{k: v for k, v in e.to_json().items() if k != "latency_ms"} for e in out]


def extracted(clip: str, method: str) -> dict:
    from replay import load_motion
    from stream.methods import keyframes_document

    path = CLIPS[clip]
    doc = keyframes_document(load_motion(path), method, 5, file=path.name)
    return doc


def evaluated() -> dict:
    from stream.evaluation.evaluate import evaluate_files

    run = evaluate_files([CLIPS["walk-bvh"], CLIPS["walk-amc"]], k=None, ratio=0.05, methods=EVALUATE_METHODS)
    doc = run.to_json()
    for c in doc["clips"]:
        c["file"] = Path(c["file"]).name
    return doc


def outputs() -> dict[str, str]:
    """Every golden file's name and the text it should hold now."""
    files = {f"events-{s}.jsonl": "".join(json.dumps(e) + "\n" for e in events(s)) for s in ("error", "thesis")}
    for clip in CLIPS:
        for method in EXTRACT_METHODS:
            files[f"extract-{clip}-{method}.json"] = json.dumps(extracted(clip, method), indent=1) + "\n"
    files["evaluate.json"] = json.dumps(evaluated(), indent=1) + "\n"
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="write the golden files anew (on purpose only)")
    args = parser.parse_args(argv)
    GOLDEN.mkdir(parents=True, exist_ok=True)
    changed = 0
    for name, text in outputs().items():
        path = GOLDEN / name
        if path.exists() and path.read_text() == text:
            continue
        changed += 1
        if args.write:
            path.write_text(text)
        print(f"{'wrote' if args.write else 'differs'}: {path.relative_to(ROOT)}")
    if not changed:
        print("every golden file is as the code gives it")
    return 0 if args.write or not changed else 1


if __name__ == "__main__":
    sys.exit(main())
