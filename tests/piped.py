"""A child process's pipe read on a thread, line by line: waited on for a line holding some text,
event-driven and bounded, and read whole once the child has closed it.

Reading a few lines with ``readline()`` and then the rest with ``communicate()`` loses lines:
``readline()`` reads ahead into the file object's buffer, and ``communicate(timeout=...)`` reads
the descriptor itself, so whatever came in the same chunk as the lines read is gone. A monitor that
says "listening on" and a NatNet server's version in one breath lost the second that way (CI,
test_studio). Here one thread reads every line, and the tests look at what it has kept."""

from __future__ import annotations

import subprocess
import threading
import time
from typing import IO

__all__ = ["PipeLines", "piped"]


def piped(proc: subprocess.Popen) -> tuple[PipeLines, PipeLines]:
    """A child's stdout and stderr (both ``subprocess.PIPE``, text), each read by a
    :class:`PipeLines`: neither waits on the other, and ``communicate()`` is not needed."""
    assert proc.stdout is not None and proc.stderr is not None, "both pipes, please"
    return PipeLines(proc.stdout), PipeLines(proc.stderr)


class PipeLines:
    """Every line of ``pipe`` (a text pipe of a ``subprocess.Popen``) so far in :attr:`lines`,
    newlines kept, with :attr:`times` when each was read (perf_counter s); :attr:`closed` once the
    child has closed it (it exited), and this side has closed it too."""

    def __init__(self, pipe: IO[str]) -> None:
        self.pipe = pipe
        self.lines: list[str] = []
        self.times: list[float] = []
        self.closed = False
        self._said = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for line in self.pipe:
                with self._said:
                    self.lines.append(line)
                    self.times.append(time.perf_counter())
                    self._said.notify_all()
        finally:
            self.pipe.close()  # read to its end: closed here, as communicate() would
            with self._said:
                self.closed = True
                self._said.notify_all()

    def wait_for(self, text: str, timeout: float) -> str | None:
        """The first line holding ``text``, waited for up to ``timeout`` s; None when it did not come
        in time or the pipe closed without it."""

        def first() -> str | None:
            return next((line for line in self.lines if text in line), None)

        with self._said:
            self._said.wait_for(lambda: first() is not None or self.closed, timeout)
            return first()

    def line_with(self, text: str, timeout: float) -> str:
        """:meth:`wait_for`, asserted: AssertionError saying what came instead when it did not."""
        line = self.wait_for(text, timeout)
        assert line is not None, f"no line with {text!r} within {timeout} s: {self.text()!r}"
        return line

    def said(self, text: str) -> list[str]:
        """The lines so far holding ``text``."""
        with self._said:
            return [line for line in self.lines if text in line]

    def text(self) -> str:
        """Every line so far, joined."""
        with self._said:
            return "".join(self.lines)

    def join(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the child to close the pipe; True once it has."""
        self._reader.join(timeout)
        return not self._reader.is_alive()

    def rest(self, timeout: float) -> str:
        """Every line, once the child has closed the pipe (waited for up to ``timeout`` s, then
        AssertionError)."""
        assert self.join(timeout), f"the pipe still open after {timeout} s: {self.text()!r}"
        return self.text()
