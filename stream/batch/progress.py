"""One progress bar for a whole run on stderr: clips done of the total, the time elapsed, an
estimate of the time left. Drawn on a terminal; when stderr is piped (a log, CI), the same as a
line every :data:`EVERY` seconds instead, so a long run is never silent."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["EVERY", "ProgressBar", "clock"]

#: Seconds between two progress lines when stderr is not a terminal.
EVERY = 10.0


def clock(seconds: float) -> str:
    """``1:02:03`` or ``2:03``."""
    s = int(round(seconds))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


class ProgressBar:
    """``[#####     ] 12/19 clips  1:02 elapsed  ~0:40 left``; the estimate from the clips this
    run computed (clips reused from an earlier run count as done at once)."""

    def __init__(self, total: int, stream: TextIO | None = None, width: int = 24, label: str = "kfm") -> None:
        self.total, self.width, self.label = total, width, label
        self.stream = stream if stream is not None else sys.stderr
        self.shown = self.stream.isatty()
        self.t0 = self.last_line = time.monotonic()
        self.done = self.skipped = 0

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        bar = "#" * (self.width * self.done // max(self.total, 1))
        computed = self.done - self.skipped
        left = self.total - self.done
        if left == 0:
            eta = ""
        elif computed > 0:
            eta = f"  ~{clock(elapsed / computed * left)} left"
        else:
            eta = "  estimating"
        return f"[{bar:<{self.width}}] {self.done}/{self.total} clips  {clock(elapsed)} elapsed{eta}"

    def advance(self, skipped: bool = False) -> None:
        self.done += 1
        self.skipped += skipped
        self.draw()

    def draw(self) -> None:
        if self.shown:
            self.stream.write(f"\r{self.line():<79}")
            self.stream.flush()
        elif time.monotonic() - self.last_line >= EVERY and self.done < self.total:
            self.last_line = time.monotonic()
            self.stream.write(f"{self.label}: {self.line().split('] ', 1)[1]}\n")
            self.stream.flush()

    def clear(self) -> None:
        """Blank the bar's line (before printing something else), to be drawn again."""
        if self.shown:
            self.stream.write("\r" + " " * 79 + "\r")
            self.stream.flush()

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
            self.shown = False  # closed: once
