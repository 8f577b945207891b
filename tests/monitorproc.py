"""``kfm monitor`` as a process of its own, for the tests and benchmarks that run several (the
cluster's): its stderr lines kept with their arrival times, read on a thread, waited on
event-driven and bounded."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

__all__ = ["EXIT", "MonitorProcess"]

EXIT = "<exit>"  # the line kept when its stderr closes (it exited)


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
        self.lines: list[str] = []
        self.times: list[float] = []
        self._said = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stderr:  # type: ignore[union-attr]
            self._keep(line.rstrip())
        self._keep(EXIT)

    def _keep(self, line: str) -> None:
        with self._said:
            self.lines.append(line)
            self.times.append(time.perf_counter())
            self._said.notify_all()

    def wait_for(self, text: str, timeout: float = 60.0) -> str | None:
        """The first line holding ``text``, waited for up to ``timeout`` s (None: not in time)."""
        with self._said:
            self._said.wait_for(lambda: any(text in line for line in self.lines), timeout)
            return next((line for line in self.lines if text in line), None)

    def said(self, text: str) -> list[str]:
        """The lines so far holding ``text``."""
        with self._said:
            return [line for line in self.lines if text in line]

    def first(self, text: str, after: float = 0.0) -> float | None:
        """When the first line holding ``text`` read at ``after`` or later was read."""
        with self._said:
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
        self._reader.join(10)
        self.process.stderr.close()  # type: ignore[union-attr]
        return code
