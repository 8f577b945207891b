"""Where the benchmarks' numbers go: printed, and written into docs/benchmarks.md by ``make bench``.

Each benchmark script reports rows (what, measured, goal, met) and, at the end, replaces its own
section of docs/benchmarks.md (between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``) with a
table headed by the machine and the date, so the figures the docs show are the last run's, never
copied by hand.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "benchmarks.md"


class Record:
    def __init__(self, name: str, title: str, width: int = 52) -> None:
        self.name, self.title, self.width = name, title, width
        self.rows: list[tuple[str, str, str, bool]] = []

    def report(self, what: str, value: str, goal: str = "", ok: bool = True) -> bool:
        """Print one row and keep it for the docs; returns ``ok``."""
        print(f"{what:<{self.width}} {value:>16}   goal {goal:<14} {'ok' if ok else 'MISSED'}", flush=True)
        self.rows.append((what, value, goal, ok))
        return ok

    def write(self, doc: Path = DOC) -> None:
        """Replace this benchmark's section of ``doc`` (appended if the markers are not there yet)."""
        import numpy as np

        when = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        machine = (
            f"{platform.machine()} ({cpu_model()}), {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
            f"numpy {np.__version__}, {blas_kernels()}"
        )
        lines = [
            f"<!-- bench:{self.name} -->",
            f"{self.title}: {when}, {machine}.",
            "",
            "| what | measured | goal | |",
            "|---|---|---|---|",
        ]
        lines += [f"| {w} | {v} | {g} | {'ok' if ok else '**missed**'} |" for w, v, g, ok in self.rows]
        lines.append(f"<!-- /bench:{self.name} -->")
        block = "\n".join(lines)
        text = doc.read_text() if doc.exists() else "# Benchmarks\n"
        pattern = re.compile(rf"<!-- bench:{re.escape(self.name)} -->.*?<!-- /bench:{re.escape(self.name)} -->", re.S)
        text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
        doc.write_text(text)
        print(f"wrote {doc.relative_to(doc.parents[1])} ({self.name})", flush=True)


def cpu_model() -> str:
    """The processor's name as Linux gives it ("unknown CPU" elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    except OSError:
        names = []
    return names[0] if names else platform.processor() or "unknown CPU"


def blas_kernels() -> str:
    """The BLAS libraries loaded and the kernel each runs (threadpoolctl), e.g. "OpenBLAS 0.3.31
    SkylakeX": a machine whose environment forces a kernel (OPENBLAS_CORETYPE) measures another."""
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS beside numpy's)
    from threadpoolctl import threadpool_info

    seen = []
    for lib in threadpool_info():
        if lib.get("user_api") == "blas":
            name = "OpenBLAS" if lib.get("internal_api") == "openblas" else lib.get("internal_api", "BLAS")
            seen.append(f"{name} {lib.get('version', '')} {lib.get('architecture', '')}".strip())
    return ", ".join(dict.fromkeys(seen)) or "no BLAS found"
