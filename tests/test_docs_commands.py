"""The command lines the docs give a user, run as written: each line of examples/README.md's "run it"
column, and docs/batch.md's block (but the line that needs a dask cluster at another machine).

Written lines use the default ports (5570, 5571, 9000) a user's own monitor or viewer may hold, so
each runs in a network namespace of its own (``unshare --net``, its loopback brought up): the ports are
its own, and nothing it sends can leave it. ``kfm`` is this venv's, first on PATH, as ``source
.venv/bin/activate`` makes it. Each line must end by itself, exit 0, within the timeout.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import CMU_AMC, CMU_ASF

from replay.data import DEMO_CLIP

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TIMEOUT = 180


def _namespaces_work() -> bool:
    if not (shutil.which("unshare") and shutil.which("ip")):
        return False
    r = subprocess.run(["unshare", "--net", "ip", "link", "set", "lo", "up"], capture_output=True, timeout=30)
    return r.returncode == 0


NAMESPACES = _namespaces_work()
needs_namespace = pytest.mark.skipif(
    not NAMESPACES, reason="needs unshare --net and ip (root): the lines use fixed ports, run in their own namespace"
)


def run_line(line: str, cwd: Path, home: Path | None = None) -> subprocess.CompletedProcess:
    """``line`` in bash, in a network namespace of its own, with this venv first on PATH."""
    env = {**os.environ, "PATH": f"{BIN}:{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg"}
    if home is not None:
        env["HOME"] = str(home)
    env.pop("DISPLAY", None)
    script = f"ip link set lo up\nset -e\n{line}\n"
    return subprocess.run(
        ["unshare", "--net", "bash", "-c", script],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        start_new_session=True,
    )


def example_lines() -> list[str]:
    """The last column of examples/README.md's table: one command line per script."""
    lines = []
    for row in (ROOT / "examples" / "README.md").read_text().splitlines():
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[2].startswith("`") and cells[2].endswith("`"):
            lines.append(cells[2].strip("`"))
    return lines


def test_the_examples_table_gives_a_line_for_every_script():
    lines = example_lines()
    scripts = sorted(p.name for p in (ROOT / "examples").iterdir() if p.suffix in (".py", ".sh"))
    assert len(lines) == len(scripts) and all(any(s in line for line in lines) for s in scripts)


@pytest.mark.slow
@needs_namespace
@pytest.mark.parametrize("line", example_lines(), ids=lambda line: re.findall(r"examples/(\w+)", line)[0])
def test_each_examples_line_runs_as_written_and_ends_by_itself(line):
    r = run_line(line, ROOT)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:])
    assert r.stdout.strip()  # it printed what it received


@pytest.mark.slow
@needs_namespace
def test_the_batch_pages_block_runs_as_written(tmp_path):
    """docs/batch.md's lines, with a home whose ~/mocap holds the shipped clips; the quoted '~' in the glob
    is expanded as the shell would expand it unquoted."""
    text = (ROOT / "docs" / "batch.md").read_text()
    block = re.search(r"```sh\n(.*?)```", text, re.S).group(1).splitlines()
    lines = [line for line in block if line.strip() and "--scheduler" not in line]
    assert len(lines) == 3 and "'~/mocap/**/walk*.bvh'" in lines[2]
    home = tmp_path / "home"
    (home / "mocap" / "cmu" / "16").mkdir(parents=True)
    (home / "mocap" / "takes").mkdir()
    shutil.copy(CMU_AMC, home / "mocap" / "cmu" / "16")
    shutil.copy(CMU_ASF, home / "mocap" / "cmu" / "16")
    shutil.copy(DEMO_CLIP, home / "mocap" / "takes" / "walk_16_15.bvh")
    work = tmp_path / "work"
    work.mkdir()
    said = []
    for line in lines:
        r = run_line(line, work, home)
        assert r.returncode == 0, (line, r.stderr[-2000:])
        said.append(r.stderr)
    assert "1 computed, 0 reused" in said[0] and "0 computed, 1 reused" in said[1]
    assert "1 computed" in said[2] and (work / "runs" / "walks" / "summary.json").is_file()
