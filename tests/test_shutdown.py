"""Stopping loses nothing silently: a monitor stopped while frames are queued processes what it
can for a bounded time, ends its streams (recordings finished), and counts the rest."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from monitorproc import zmq_endpoint
from piped import PipeLines

from replay import read_bvh
from replay.data import DEMO_CLIP

KFM = str(Path(sys.executable).parent / "kfm")
TIMEOUT = 60


def counts(line: str) -> dict[str, int]:
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)(?:,|$)", line)}


@pytest.mark.slow
@pytest.mark.parametrize("record", [False, True], ids=["plain", "record"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_burst_then_a_signal_every_frame_processed_or_counted(tmp_path, record, sig):
    sent = 60_000
    args = [KFM, "monitor", "--zmq", "tcp://127.0.0.1:0", "--events", "", "--stats-every", "0"]
    if record:
        args += ["--record", str(tmp_path)]
    monitor = subprocess.Popen(args, stderr=subprocess.PIPE, text=True)
    said = PipeLines(monitor.stderr)
    try:
        endpoint = zmq_endpoint(said, TIMEOUT)
        replay = subprocess.run(
            [
                KFM,
                "replay",
                DEMO_CLIP,
                "--zmq",
                endpoint,
                "--speed",
                "0",
                "--loop",
                "--frames",
                str(sent),
                "--stream",
                "walk",
            ],
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
        assert replay.returncode == 0, replay.stderr
        t0 = time.monotonic()
        monitor.send_signal(sig)  # at once: the monitor is far behind such a burst
        monitor.wait(TIMEOUT)
        took = time.monotonic() - t0
        err = said.rest(TIMEOUT)
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait(30)
    assert monitor.returncode == 0 and "Traceback" not in err, err
    last = counts(err.strip().splitlines()[-1])
    # processed or counted, none lost: the stream is one replay, so no gaps or late frames either
    assert last["frames"] + last["unprocessed"] == sent, last
    assert last["gaps"] == last["late"] == last["decode_errors"] == 0 and last["ended"] == 1, last
    assert took < 10, took  # bounded: a second of processing, half a second of counting, the ending
    if record:
        take = read_bvh(tmp_path / "walk.bvh")
        assert take.n_frames == last["frames"]  # the take holds every processed frame
        keys = (tmp_path / "walk.keys.jsonl").read_text().splitlines()
        assert len(keys) == last["events"] > 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_on_the_listening_line_stops_the_monitor(sig):
    """The monitor says where it listens once it has taken signals and warmed up (imports, numba's
    compiles: a second or two). A signal sent on that line sets its stop: it winds down and says its
    counts. (Said before the warm-up, the signal once came inside an import, where a library
    swallowed it, and the monitor ran on, deaf to it.)"""
    monitor = subprocess.Popen(
        [KFM, "monitor", "--zmq", "tcp://127.0.0.1:0", "--events", "", "--stats-every", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    said = PipeLines(monitor.stderr)
    try:
        zmq_endpoint(said, TIMEOUT)
        monitor.send_signal(sig)  # at once
        monitor.wait(TIMEOUT)
        err = said.rest(TIMEOUT)
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait(30)
    assert monitor.returncode == 0 and "Traceback" not in err, err
    assert counts(err.strip().splitlines()[-1])["frames"] == 0, err
