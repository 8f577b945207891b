"""``kfm monitor`` as a process of its own, for the tests and benchmarks that run several (the
cluster's): its stderr lines kept with their arrival times, read on a thread
(:class:`piped.PipeLines`), waited on event-driven and bounded."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

from piped import PipeLines

__all__ = ["EXIT", "MonitorProcess", "zmq_endpoint"]

EXIT = "<exit>"  # the line kept when its stderr closes (it exited)


def zmq_endpoint(said: PipeLines, timeout: float) -> str:
    """The ZeroMQ endpoint a ``kfm monitor``'s "listening on" line names (port 0 there: the one
    the kernel chose), the line waited for up to ``timeout`` s (AssertionError when it did not come)."""
    return re.search(r"zmq (tcp://[^\s,]+)", said.line_with("listening on", timeout)).group(1)


class MonitorProcess:
    """``kfm monitor --stats-every 0 FLAGS``; :attr:`lines` its stderr lines so far (``EXIT`` last
    once it has exited), :attr:`times` when each was read (perf_counter s)."""

    def __init__(self, *flags: str) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "stream.cli", "monitor", "--stats-every", "0", *flags],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._stderr = PipeLines(self.process.stderr)  # type: ignore[arg-type]

    @property
    def lines(self) -> list[str]:
        lines = [line.rstrip() for line in self._stderr.lines]
        return lines + [EXIT] if self._stderr.closed else lines

    @property
    def times(self) -> list[float]:
        return list(self._stderr.times)

    def wait_for(self, text: str, timeout: float = 60.0) -> str | None:
        """The first line holding ``text``, waited for up to ``timeout`` s (None: not in time, or it exited)."""
        line = self._stderr.wait_for(text, timeout)
        return None if line is None else line.rstrip()

    def said(self, text: str) -> list[str]:
        """The lines so far holding ``text``."""
        return [line.rstrip() for line in self._stderr.said(text)]

    def first(self, text: str, after: float = 0.0) -> float | None:
        """When the first line holding ``text`` read at ``after`` or later was read."""
        return next((t for t, line in zip(self.times, self.lines) if text in line and t >= after), None)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        """Signal it (SIGTERM: it winds down), wait up to ``timeout`` s (then kill it); its exit code."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            code = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait(10)
        self._stderr.join(10)
        self.process.stderr.close()  # type: ignore[union-attr]
        return code
