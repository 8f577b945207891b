"""Library runs: `kfm evaluate` over the shared set on one process and on a local dask cluster, and a
synthetic library of short clips to show the engine's cost per clip.

    python tests/benchmarks/batch.py [--quick]

1. ``kfm evaluate DATA --ratio 0.05 --jobs 1`` and ``--jobs 2``, one after the other in this run:
   the wall times, the speed-up (goal: at least 1.7 on two cores) and whether the two JSON
   documents are the same.
2. A library of 500 short clips made from the shared BVH files (cuts of 60 to 180 frames, and
   rigid copies of them: turned about the vertical and moved on the floor), ``kfm extract --jobs 1``
   and ``--jobs 2``: clips per second, and the engine's overhead per clip.

Writes its table into docs/benchmarks.md (full runs only).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from record import Record

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
from conftest import DATA  # noqa: E402

KFM = str(Path(sys.executable).parent / "kfm")
RECORD = Record("batch", "`tests/benchmarks/batch.py`", width=60)
report = RECORD.report


def timed(*args: str) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    r = subprocess.run([KFM, *args], capture_output=True, text=True)
    return time.perf_counter() - t0, r


def bench_shared_set(folder: Path) -> bool:
    with tempfile.TemporaryDirectory() as tmp:
        one, two = Path(tmp) / "one.json", Path(tmp) / "two.json"
        t1, r1 = timed("evaluate", str(folder), "--ratio", "0.05", "--jobs", "1", "-q", "--json", str(one))
        t2, r2 = timed("evaluate", str(folder), "--ratio", "0.05", "--jobs", "2", "-q", "--json", str(two))
        if r1.returncode or r2.returncode:
            print(r1.stderr[-2000:], r2.stderr[-2000:], file=sys.stderr)
            return report("kfm evaluate on the shared set", "failed", "", False)
        a, b = json.loads(one.read_text()), json.loads(two.read_text())
        clips = len(a["clips"])
    ok = report(f"kfm evaluate, {clips} shared clips, --ratio 0.05, --jobs 1", f"{t1:.1f} s", "")
    ok &= report("  --jobs 2 (a local dask cluster)", f"{t2:.1f} s", "")
    ok &= report("  speed-up", f"{t1 / t2:.2f}x", ">= 1.7x", t1 / t2 >= 1.7)
    return ok & report("  the two JSON documents", "identical" if a == b else "DIFFER", "identical", a == b)


def synthetic_library(folder: Path, n: int) -> int:
    """``n`` short clips from the shared BVH files: cuts, and cuts turned and moved; their frames."""
    from replay import load_motion, write_bvh
    from replay.kinematics import quat_mul

    rng = np.random.default_rng(0)
    sources = [load_motion(p) for p in sorted((DATA / "bvh").glob("*.bvh"))]
    frames = 0
    for i in range(n):
        m = sources[i % len(sources)]
        length = int(rng.integers(60, 181))
        length = min(length, m.n_frames)
        start = int(rng.integers(0, m.n_frames - length + 1))
        cut = m.frames(slice(start, start + length))
        if i % 2:  # a rigid copy: turned about +Y and moved on the floor
            angle = rng.uniform(0, 2 * np.pi)
            turn = np.array([0.0, np.sin(angle / 2), 0.0, np.cos(angle / 2)])  # (x, y, z, w)
            c, s = np.cos(angle), np.sin(angle)
            rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
            translations = cut.translations.copy()
            translations[:, 0] = translations[:, 0] @ rot.T + rng.uniform(-2, 2, 3) * [1, 0, 1] * m.height
            rotations = cut.rotations.copy()
            rotations[:, 0] = quat_mul(np.broadcast_to(turn, rotations[:, 0].shape), rotations[:, 0])
            cut = dataclasses.replace(cut, rotations=rotations, translations=translations)
        write_bvh(folder / f"clip{i:04d}.bvh", cut)
        frames += length
    return frames


def bench_overhead(n: int) -> bool:
    """``kfm extract`` over a fifth of the library and over all of it, in this process and on a
    local cluster of two: the slope between the two is the wall time per clip, the rest the start-up."""
    import shutil

    with tempfile.TemporaryDirectory() as tmp:
        lib, part = Path(tmp) / "lib", Path(tmp) / "part"
        lib.mkdir()
        part.mkdir()
        frames = synthetic_library(lib, n)
        small = n // 5
        for f in sorted(lib.glob("*.bvh"))[:small]:
            shutil.copy(f, part / f.name)
        walls = {}
        for jobs in ("1", "2"):
            for folder, count in ((part, small), (lib, n)):
                wall, r = timed("extract", str(folder), "--jobs", jobs, "--out", f"{tmp}/out-{jobs}-{count}")
                if r.returncode:
                    print(r.stderr[-2000:], file=sys.stderr)
                    return report("kfm extract on the synthetic library", "failed", "", False)
                walls[jobs, count] = (wall, sorted(r.stdout.splitlines()))
        again, r3 = timed("extract", str(lib), "--jobs", "2", "--out", f"{tmp}/out-2-{n}")
    same = walls["1", n][1] == walls["2", n][1]
    ok = report(f"kfm extract, {n} short clips ({frames:,} frames), --jobs 1", f"{walls['1', n][0]:.1f} s", "")
    ok &= report("  --jobs 2 (a local dask cluster)", f"{walls['2', n][0]:.1f} s", "")
    for jobs, where in (("1", "this process"), ("2", "2 workers")):
        per = (walls[jobs, n][0] - walls[jobs, small][0]) / (n - small)
        fixed = walls[jobs, small][0] - small * per
        ok &= report(
            f"  {where}: wall time per clip, start-up (from {small} and {n} clips)",
            f"{per * 1e3:.1f} ms, {fixed:.1f} s",
            "",
        )
    ok &= report("  resumed, every result reused", f"{again:.1f} s", "")
    failed = "0 computed" not in r3.stderr
    return ok & report("  the same keyframes from both", "yes" if same else "NO", "yes", same and not failed)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small synthetic library, no shared-set run")
    args = parser.parse_args(argv)
    if not (DATA / "bvh").is_dir():
        print(f"no benchmark data: {DATA}", file=sys.stderr)
        return 2
    ok = True
    if not args.quick:
        ok &= bench_shared_set(DATA)
    ok &= bench_overhead(60 if args.quick else 500)
    if not args.quick:
        RECORD.write()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
