"""Coverage-guided fuzzing with atheris (libFuzzer): ``make fuzz`` runs every target for FUZZ_SECONDS each.

    python tests/fuzz/run.py TARGET SECONDS

TARGET is one of tests/fuzz/targets.py's (bvh, asfamc, wire, natnet, mvn, rokoko, neuron). The corpus
starts from the target's seeds in a temporary folder; an input that raises anything but the clean error,
takes over 10 s or over 2 GiB is saved under tests/data/fuzz-crashes/TARGET/ (libFuzzer's crash-*,
timeout-*, oom-* files), where ``make test`` replays it. Prints the inputs tried and the outcome.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import atheris

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE.parents[1])]

with atheris.instrument_imports(include=["replay", "stream.sources"]):
    import replay.formats.asfamc  # noqa: F401
    import replay.formats.bvh  # noqa: F401
    import replay.limits  # noqa: F401
    import replay.wire  # noqa: F401
    import replay.wire.bodies  # noqa: F401
    import replay.wire.mvn  # noqa: F401
    import replay.wire.natnet  # noqa: F401
    import replay.wire.natnet_client  # noqa: F401
    import replay.wire.neuron  # noqa: F401
    import replay.wire.rokoko  # noqa: F401
    import replay.wire.studio  # noqa: F401
    import stream.sources.natnet  # noqa: F401
    import stream.sources.studio  # noqa: F401

from fuzz.targets import TARGETS, seeds  # noqa: E402


def main() -> int:
    if len(sys.argv) != 3 or sys.argv[1] not in TARGETS:
        print(f"usage: run.py {{{','.join(TARGETS)}}} SECONDS", file=sys.stderr)
        return 2
    target, seconds = sys.argv[1], int(sys.argv[2])
    crashes = HERE.parent / "data" / "fuzz-crashes" / target
    crashes.mkdir(parents=True, exist_ok=True)
    corpus = Path(tempfile.mkdtemp(prefix=f"kfm-fuzz-{target}-"))
    for k, seed in enumerate(seeds(target)):
        (corpus / f"seed-{k}").write_bytes(seed)
    one = TARGETS[target]
    atheris.Setup(
        [
            sys.argv[0],
            str(corpus),
            f"-max_total_time={seconds}",
            "-timeout=10",
            "-rss_limit_mb=2048",
            "-max_len=65536",
            f"-artifact_prefix={crashes}/",
            "-print_final_stats=1",
        ],
        lambda data: one(bytes(data)),
    )
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main())
