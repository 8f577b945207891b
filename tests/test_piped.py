"""The tests' pipe reader (tests/piped.py) keeps what came in one chunk with the line waited for,
which readline() then communicate() lose (the CI failure that made it)."""

from __future__ import annotations

import subprocess
import sys

from piped import PipeLines

TIMEOUT = 60
TWO_AT_ONCE = "import sys; sys.stderr.write('listening on x\\nNatNet 4.1\\n'); sys.stderr.flush(); print('out')"


def test_readline_then_communicate_loses_what_came_in_the_same_chunk():
    """Why PipeLines exists: if this ever passes, Python stopped losing it."""
    p = subprocess.Popen([sys.executable, "-c", TWO_AT_ONCE], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stderr.readline() == "listening on x\n"
    out, err = p.communicate(timeout=TIMEOUT)
    assert out == "out\n" and err == ""


def test_pipe_lines_keep_every_line_and_close_the_pipe():
    p = subprocess.Popen([sys.executable, "-c", TWO_AT_ONCE], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    printed, said = PipeLines(p.stdout), PipeLines(p.stderr)
    assert said.line_with("listening", TIMEOUT) == "listening on x\n"
    assert p.wait(TIMEOUT) == 0
    assert said.rest(TIMEOUT) == "listening on x\nNatNet 4.1\n" and printed.rest(TIMEOUT) == "out\n"
    assert said.closed and p.stderr.closed and said.said("NatNet") == ["NatNet 4.1\n"]
    assert said.wait_for("never said", TIMEOUT) is None  # closed without it: at once, not after the timeout
    assert len(said.times) == 2 and said.times[0] <= said.times[1]
