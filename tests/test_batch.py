"""Library runs: clips found by path, folder and glob; one result per clip, resumable; the same
results in this process, on a local dask cluster and on a real dask cluster of subprocesses,
with a worker killed in the middle."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from replay import load_motion, write_bvh
from replay.data import DEMO_CLIP

BIN = Path(sys.executable).parent
KFM, DASK = str(BIN / "kfm"), str(BIN / "dask")
TIMEOUT = 120.0
#: Cuts of the demo walk (471 frames): (folder, name, first, last frame).
CUTS = [("a", "walk", 0, 160), ("b", "walk", 100, 300), ("b/deep", "turn", 250, 471), ("c", "step", 40, 140)]


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    """Four BVH cuts of the demo walk in nested folders, two with the same base name."""
    root = tmp_path_factory.mktemp("library")
    walk = load_motion(DEMO_CLIP)
    for folder, name, a, b in CUTS:
        (root / folder).mkdir(parents=True, exist_ok=True)
        write_bvh(root / folder / f"{name}.bvh", walk.frames(slice(a, b)))
    return root


def kfm(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([KFM, *map(str, args)], capture_output=True, text=True, timeout=TIMEOUT, **kw)


def results(out: Path) -> dict[str, dict]:
    """Clip path -> its stored result document."""
    docs = [json.loads(p.read_text()) for p in sorted((out / "clips").glob("*.json"))]
    return {d["clip"]: d["result"] for d in docs}


def test_clips_are_found_by_file_folder_and_glob_once_each_with_names_that_never_collide(library):
    from stream.batch.library import find_clips

    clips = find_clips([str(library), str(library / "a" / "walk.bvh"), str(library / "**" / "walk.bvh")])
    assert [c.path.relative_to(library).as_posix() for c in clips] == [
        "a/walk.bvh",
        "b/deep/turn.bvh",
        "b/walk.bvh",
        "c/step.bvh",
    ]
    assert len({c.name for c in clips}) == 4 and all(c.name.startswith(c.path.stem + "-") for c in clips)
    assert [c.frames for c in clips] == [160, 221, 200, 100]  # from the BVH header, for the schedule
    with pytest.raises(ValueError, match=r"no \.bvh or \.amc files match"):
        find_clips([str(library / "*.amc")])


@pytest.mark.slow
def test_a_library_on_a_local_cluster_gives_what_one_process_gives_and_resumes(library, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    r1 = kfm("extract", library, "-k", "4", "--jobs", "1", "--out", one)
    assert r1.returncode == 0, r1.stderr
    assert "4 clips: 4 computed, 0 reused, 0 failed" in r1.stderr and "this process" in r1.stderr
    r2 = kfm("extract", library, "-k", "4", "--jobs", "2", "--out", two)
    assert r2.returncode == 0, r2.stderr
    assert "4 computed" in r2.stderr and "a local cluster of 2 processes" in r2.stderr
    assert results(one) == results(two) and len(results(one)) == 4  # field by field
    assert sorted(r1.stdout.splitlines()) == sorted(r2.stdout.splitlines())  # one line per clip, any order
    for out in (one, two):
        with open(out / "results.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert [Path(r["file"]).relative_to(library).as_posix() for r in rows] == [
            "a/walk.bvh",
            "b/deep/turn.bvh",
            "b/walk.bvh",
            "c/step.bvh",
        ]
        assert all(len(r["keyframes"].split()) == 4 and r["error"] == "" for r in rows)
    summary = json.loads((one / "summary.json").read_text())
    assert (summary["clips"], summary["computed"], summary["failed"]) == (4, 4, 0)
    # resumed: nothing redone; a changed clip is redone alone; other settings or --force redo all
    r = kfm("extract", library, "-k", "4", "--jobs", "1", "--out", one)
    assert "0 computed, 4 reused" in r.stderr and sorted(r.stdout.splitlines()) == sorted(r1.stdout.splitlines())
    changed = library / "c" / "step.bvh"
    before = changed.read_bytes()
    try:
        changed.write_bytes(before.replace(b"Frame Time: 0.00833333", b"Frame Time: 0.01666667"))
        r = kfm("extract", library, "-k", "4", "--jobs", "1", "--out", one)
        assert "1 computed, 3 reused" in r.stderr, r.stderr
        assert results(one)[str(changed)]["fps"] == pytest.approx(60.0)
    finally:
        changed.write_bytes(before)
    r = kfm("extract", library, "-k", "3", "--jobs", "1", "--out", one)
    assert "4 computed, 0 reused" in r.stderr
    r = kfm("extract", library, "-k", "3", "--jobs", "1", "--out", one, "--force")
    assert "4 computed, 0 reused" in r.stderr
    assert len(list((one / "clips").glob("*.json"))) == 4 and not list(one.rglob("*.part"))


def test_a_broken_clip_is_one_line_in_the_summary_and_the_others_go_on(library, tmp_path):
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out = tmp_path / "out"
    # a path that is not there is an error before any work: one line, exit 2, nothing written
    r = kfm("evaluate", library / "a", broken, tmp_path / "gone.bvh", "-k", "4", "--methods", "uniform", "--out", out)
    assert r.returncode == 2 and r.stderr.strip() == f"kfm: error: {tmp_path / 'gone.bvh'}: no such file or folder"
    assert not out.exists()
    r = kfm("evaluate", tmp_path / "missing/", "-k", "4")
    assert r.returncode == 2 and "missing: no such file or folder" in r.stderr and "computed" not in r.stderr
    r = kfm("evaluate", library / "a", broken, "-k", "4", "--methods", "uniform", "--out", out)
    assert r.returncode == 2
    # each failed clip is one line, not an error of the run (which goes on): "kfm: FILE: reason"
    errors = [line for line in r.stderr.splitlines() if "broken.bvh" in line]
    assert len(errors) == 1 and all(line.startswith("kfm: ") and "kfm: error:" not in line for line in errors)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["computed"], summary["failed"]) == (1, 1)
    assert {Path(f["file"]).name for f in summary["failures"]} == {"broken.bvh"}
    assert set(summary["summary"]) == {"optimal", "uniform"}
    assert len(results(out)) == 1  # failures are not stored: the next run tries them again
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows if r["file"].endswith("walk.bvh")] == ["optimal", "uniform"]
    assert [r["error"] != "" for r in rows if not r["file"].endswith("walk.bvh")] == [True]


def test_library_flags_are_checked(library, tmp_path):
    (tmp_path / "a-file").write_text("")
    r = kfm("extract", library, "--out", tmp_path / "a-file")
    assert r.returncode == 2 and f"--out {tmp_path / 'a-file'}: cannot make the folder" in r.stderr
    r = kfm("extract", library, "--json", tmp_path / "x.json")
    assert r.returncode == 2 and "--json is for one file" in r.stderr
    r = kfm("extract", library, "--force")
    assert r.returncode == 2 and "--force redoes the results in --out DIR" in r.stderr
    r = kfm("evaluate", library, "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "o")
    assert r.returncode == 2 and "--scheduler tcp://127.0.0.1:9: cannot connect" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


class Cluster:
    """A real dask cluster: ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 with
    kernel-chosen ports, each in its own process group, ended by :meth:`close`."""

    def __init__(self, folder: Path, workers: int = 2) -> None:
        self.file = folder / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.logs = folder
        scheduler = self._start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard")
        deadline = time.monotonic() + TIMEOUT
        while not self.file.is_file() or not self.file.read_text().strip():
            assert time.monotonic() < deadline and scheduler.poll() is None, self.log("scheduler")
            time.sleep(0.05)
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [
            self._start(f"worker{i}", "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard")
            for i in range(workers)
        ]
        from distributed import Client

        with Client(self.address, timeout=TIMEOUT) as client:
            client.wait_for_workers(workers, timeout=TIMEOUT)

    def _start(self, role: str, *args: str) -> subprocess.Popen:
        log = open(self.logs / f"{role}.log", "w")  # noqa: SIM115 (closed with the process)
        command = "scheduler" if role == "scheduler" else "worker"
        proc = subprocess.Popen(
            [DASK, command, *args, "--scheduler-file", str(self.file)],
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        proc.log = log  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def log(self, role: str) -> str:
        return (self.logs / f"{role}.log").read_text()[-3000:]

    def kill(self, proc: subprocess.Popen) -> None:
        """SIGKILL the process group: the nanny and its worker die at once, as a crashed machine would."""
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(TIMEOUT)

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(30)
            proc.log.close()  # type: ignore[attr-defined]


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    yield c
    c.close()


@pytest.mark.slow
def test_a_real_dask_cluster_gives_the_same_results_even_when_a_worker_is_killed(library, tmp_path, cluster):
    from stream.batch.engine import run_batch
    from stream.batch.library import find_clips

    # twelve clips, so that some are still running or waiting when a worker dies
    walk = load_motion(DEMO_CLIP)
    more = tmp_path / "more"
    more.mkdir()
    for n in range(8):
        write_bvh(more / f"cut{n}.bvh", walk.frames(slice(20 * n, 20 * n + 260)))
    broken = more / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    clips = find_clips([str(library), str(more)])
    settings = {
        "k": 5,
        "ratio": None,
        "methods": ["optimal", "uniform", "greedy", "stream"],
        "curve_ratios": [],
        "max_latency": 1.0,
        "key_error": 0.01,
    }
    alone = run_batch("evaluate", clips, settings, jobs=1)
    assert [o.clip.path.name for o in alone.failed] == ["broken.bvh"]
    seen: list[str] = []

    def on_outcome(outcome) -> None:
        seen.append(outcome.clip.name)
        if len(seen) == 1:  # one clip done: kill a worker while the others run
            cluster.kill(cluster.workers[0])

    out = tmp_path / "out"
    run = run_batch("evaluate", clips, settings, out=out, scheduler=cluster.address, on_outcome=on_outcome)
    assert cluster.workers[0].poll() is not None and cluster.workers[1].poll() is None
    assert sorted(seen) == sorted(c.name for c in clips)  # every clip exactly once
    assert run.engine == f"the dask cluster at {cluster.address}" and run.workers == 2
    assert [o.result for o in run.outcomes] == [o.result for o in alone.outcomes]  # field by field
    # the broken clip: the same line as in this process, saying which worker read it
    (failed,) = run.failed
    assert failed.error.startswith(alone.failed[0].error + " (on worker tcp://127.0.0.1:")
    assert len(results(out)) == len(clips) - 1
    # resumed on the cluster: every good clip reused, the broken one tried again
    again = run_batch("evaluate", clips, settings, out=out, scheduler=cluster.address)
    assert again.counts == {"clips": len(clips), "computed": 0, "reused": len(clips) - 1, "failed": 1}
    assert [o.result for o in again.outcomes] == [o.result for o in alone.outcomes]
    assert "Remove worker" in cluster.log("scheduler")  # the scheduler saw it go, and rescheduled its work
    # long clips first: the first to finish was among the longest
    frames = {c.name: c.frames for c in clips}
    assert frames[seen[0]] >= sorted(frames.values())[len(clips) // 2]


@pytest.mark.slow
def test_a_worker_that_cannot_open_a_path_says_which_worker_in_one_line(cluster):
    from distributed import Client

    from stream.batch.tasks import extract_clip

    with Client(cluster.address, timeout=TIMEOUT) as client:
        doc = client.submit(extract_clip, "/nowhere/walk.bvh", {"k": 3, "features": "lri", "seed": 0}).result(TIMEOUT)
    assert doc["error"].startswith("/nowhere/walk.bvh: no such file (on worker tcp://127.0.0.1:")
    assert "\n" not in doc["error"] and np.isscalar(doc["error"])


def test_the_progress_bar_counts_clips_estimates_the_rest_and_stays_quiet_when_piped():
    import io

    from stream.batch.progress import ProgressBar, clock

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    bar = ProgressBar(4, stream=term, width=8)
    bar.t0 -= 10.0  # ten seconds in
    bar.advance(skipped=True)  # reused: done at once, not in the estimate
    assert bar.line() == "[##      ] 1/4 clips  0:10 elapsed  estimating"
    bar.advance()
    assert bar.line() == "[####    ] 2/4 clips  0:10 elapsed  ~0:20 left"  # 10 s for one computed clip, two left
    bar.advance()
    bar.advance()
    assert bar.line().endswith("4/4 clips  0:10 elapsed") and term.getvalue().count("\r") == 4
    piped = io.StringIO()
    quiet = ProgressBar(3, stream=piped)
    quiet.advance()
    quiet.close()
    assert piped.getvalue() == ""
    assert (clock(62), clock(3723)) == ("1:02", "1:02:03")


def test_a_task_that_raises_something_unexpected_is_one_line_naming_the_clip():
    # not bad input but a bug: the run goes on, with one line (the clip, the exception, where it was
    # raised), not the worker's whole traceback
    from stream.batch.tasks import _guarded

    def broken():
        return {"result": int("9" * 30) // 0}

    doc = _guarded(broken, "lib/walk.amc")
    assert list(doc) == ["error"] and "\n" not in doc["error"]
    assert doc["error"].startswith("lib/walk.amc: ZeroDivisionError at test_batch.py:")
    assert doc["error"].endswith("(a bug, please report it)")
