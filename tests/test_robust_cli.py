"""The command line as a new user meets it: one clear line and exit 2 for bad input, viewer modes that never
stall or hang, and every command ending within 2 s of SIGINT or SIGTERM. Each test is named after what it proves."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from monitorproc import zmq_endpoint
from piped import PipeLines

from replay.data import DEMO_CLIP

KFM = shutil.which("kfm", path=str(Path(sys.executable).parent)) or shutil.which("kfm")
TIMEOUT = 60
#: a monitor's input and event endpoints on loopback, on ports the kernel picks
LOOPBACK = ["--zmq", "tcp://127.0.0.1:0", "--events", "tcp://127.0.0.1:0"]


def kfm(*args, cwd=None, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([KFM, *map(str, args)], capture_output=True, text=True, timeout=TIMEOUT, cwd=cwd, env=env)


def one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kfm: error: ") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def silent_viewer():
    """A 'viewer' that accepts connections and never answers (a hung process, a wrong service)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    yield f"rerun+http://127.0.0.1:{srv.getsockname()[1]}/proxy"
    srv.close()


def test_extract_json_to_stdout_prints_the_json_alone():
    r = kfm("extract", DEMO_CLIP, "-k", "3", "--json", "-")
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["keyframes"]) == 3


@pytest.mark.parametrize(
    "args,needle",
    [
        (["monitor", "--osc-port", "99999"], "argument --osc-port: expected a port"),
        (["demo", "--speed", "-1"], "argument --speed: expected 0 or a positive number, not '-1'"),
        (["replay", DEMO_CLIP, "--speed", "nan"], "argument --speed"),
        (["extract", DEMO_CLIP, "--seed", "-1"], "argument --seed: expected a whole number from 0 to 4294967295"),
        (["monitor", "--persist", "0"], "argument --persist: expected a whole number of at least 1"),
        (["monitor", "-k", "0"], "argument -k: expected a whole number of at least 1"),
        (["monitor", "--max-latency", "5"], "--max-latency must be under 4 s"),
        (["monitor", "--refit", "0"], "argument --refit: expected a positive number"),
        (["monitor", "--key-error", "0"], "argument --key-error: expected a positive number"),
        (["demo", "--key-error", "-1"], "argument --key-error: expected a positive number"),
        (["info", DEMO_CLIP, "--fps", "1e7"], "argument --fps: expected a frame rate from 0.1 to 10000 Hz"),
        (["info", DEMO_CLIP, "--asf", "missing.asf"], "--asf is for .amc trials"),
        (["monitor", "--rerun", "save", "/nonexistent/x.rrd"], "cannot save /nonexistent/x.rrd: /nonexistent is not"),
        (["demo", "--save", "/nonexistent/d.rrd"], "cannot save /nonexistent/d.rrd"),
        (["monitor", "--rerun", "serve", "http"], "--rerun serve: port 'http' is not a number"),
        (["monitor", "--rerun", "serve", "9876:web"], "--rerun serve: port 'web' is not a number"),
        (["demo", "--rerun", "serve", "9876:9876"], "--rerun serve 9876:9876: the gRPC server and the web viewer need"),
        (["monitor", "--rerun", "connect", "localhost:9876"], "--rerun connect: bad URL"),
        (["monitor", "--rerun", "bogus"], "--rerun: unknown mode 'bogus'"),
    ],
)
def test_bad_flags_are_one_line_naming_the_flag_exit_2(args, needle):
    assert needle in one_line_error(kfm(*args))


def test_files_the_readers_refuse_are_one_line_from_every_command(tmp_path):
    from test_robust_files import tiny_bvh

    two = tmp_path / "two.bvh"
    two.write_text(tiny_bvh(frames="2", data="0 0 0\n10 0 0\n"))
    assert "give no lri features" in one_line_error(kfm("extract", two, "--method", "thesis-lri", "-k", "2"))
    bad = tmp_path / "nan.bvh"
    bad.write_text(tiny_bvh().replace("OFFSET 0 1 0", "OFFSET nan 1 0", 1))
    for command in ("info", "extract", "compare"):
        assert f"{bad}:8: OFFSET: non-finite value 'nan'" in one_line_error(kfm(command, bad))


def test_endpoints_are_host_port_everywhere_and_a_url_too():
    port = free_port()
    for where in (f"127.0.0.1:{port}", f"tcp://127.0.0.1:{port}"):  # tcp:// optional, as OSC and VMC take it
        r = kfm("replay", DEMO_CLIP, "--zmq", where, "--wait", "0", "--frames", "3")
        assert r.returncode == 0 and f"to tcp://127.0.0.1:{port}" in r.stderr, r.stderr
    line = one_line_error(kfm("replay", DEMO_CLIP, "--zmq", "nowhere"))
    assert "argument --zmq: expected HOST:PORT or a ZeroMQ URL, not 'nowhere'" in line


def test_fps_on_a_bvh_says_that_it_overrides_the_files_rate():
    r = kfm("info", DEMO_CLIP, "--fps", "60")
    assert r.returncode == 0 and "fps       60\n" in r.stdout
    assert r.stderr.strip() == "kfm: note: --fps 60 overrides the file's 120 fps"


def test_replay_with_no_monitor_is_an_error_unless_told_to_send_anyway():
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    r = kfm("replay", DEMO_CLIP, "--zmq", endpoint, "--wait", "0.3")
    last = r.stderr.strip().splitlines()[-1]  # after the line that says what it is about to send
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert last.startswith("kfm: error: no monitor subscribed at") and "--wait 0" in last
    r = kfm("replay", DEMO_CLIP, "--zmq", endpoint, "--wait", "0", "--speed", "0", "--frames", "10")
    assert r.returncode == 0 and "sent 10 frames" in r.stderr


def test_idle_exit_fires_when_nothing_ever_arrives():
    t0 = time.monotonic()
    r = kfm("monitor", "--zmq", "tcp://127.0.0.1:0", "--events", "", "--idle-exit", "0.5", "--stats-every", "0")
    assert r.returncode == 0 and time.monotonic() - t0 < 20
    assert "frames 0" in r.stderr.strip().splitlines()[-1]


def test_compare_saves_in_the_current_folder_and_names_the_installed_viewer(tmp_path):
    r = kfm("compare", DEMO_CLIP.resolve(), "-k", "3", "--loops", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "cmu_16_15_mb75_compare.rrd").stat().st_size > 10_000
    viewer = Path(sys.executable).parent / "rerun"
    assert f"{viewer} cmu_16_15_mb75_compare.rrd" in r.stderr or "rerun cmu_16_15_mb75_compare.rrd" in r.stderr


def test_spawn_finds_the_viewer_installed_beside_python_without_path(monkeypatch):
    from stream.view.viewer import viewer_executable

    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    assert Path(viewer_executable()) == Path(sys.executable).parent / "rerun"


@pytest.mark.slow
def test_spawn_without_a_window_says_so_in_one_line_and_the_demo_goes_on():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PATH"] = "/usr/bin:/bin"  # the venv's bin is not on PATH, as for a user who did not activate it
    r = kfm("demo", "--rerun", "spawn", free_port(), "--speed", "8", env=env)
    assert r.returncode == 0, r.stderr
    assert "no rerun executable" not in r.stderr and "Traceback" not in r.stderr
    assert "kfm demo: 16 keyframes" in r.stderr or re.search(r"kfm demo: \d+ keyframes", r.stderr)


def test_connect_with_no_viewer_listening_says_so_and_the_demo_goes_on():
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    t0 = time.monotonic()
    r = kfm("demo", "--rerun", "connect", url, "--speed", "8")
    assert r.returncode == 0 and time.monotonic() - t0 < 30, r.stderr
    assert f"kfm: rerun: no Rerun viewer listening at {url}; going on without the viewer" in r.stderr.splitlines()
    assert re.search(r"kfm demo: \d+ keyframes; frames 471", r.stderr)


@pytest.mark.slow
def test_a_viewer_that_never_answers_neither_stalls_the_monitor_nor_its_exit(silent_viewer):
    monitor = subprocess.Popen(
        [
            KFM,
            "monitor",
            *LOOPBACK,
            "--rerun",
            "connect",
            silent_viewer,
            "--until-end",
            "--stats-every",
            "0",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    said = PipeLines(monitor.stderr)  # read whole: a readline() then communicate() loses what was read ahead
    try:
        endpoint = zmq_endpoint(said, TIMEOUT)
        r = kfm("replay", DEMO_CLIP, "--zmq", endpoint, "--speed", "0")
        assert r.returncode == 0, r.stderr
        t0 = time.monotonic()
        monitor.wait(TIMEOUT)
        err = said.rest(TIMEOUT)
        assert time.monotonic() - t0 < 15
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait(30)
    assert monitor.returncode == 0
    assert "frames 471" in err and "ended 1" in err
    # rerun's connect against a silent peer returns at once or never: either way one line says so
    assert "the viewer did not take the recording" in err or "did not take the connection within" in err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("mode", ["monitor", "monitor-silent-viewer", "demo-silent-viewer", "replay-loop", "listen"])
def test_every_command_ends_within_2_s_of_sigint_or_sigterm(mode, sig, silent_viewer):
    base = {
        "monitor": (["monitor", *LOOPBACK], "listening on"),
        "monitor-silent-viewer": (
            [
                "monitor",
                *LOOPBACK,
                "--rerun",
                "connect",
                silent_viewer,
            ],
            "listening on",
        ),
        "demo-silent-viewer": (["demo", "--rerun", "connect", silent_viewer, "--speed", "0.25"], "-> monitor on"),
        "replay-loop": (
            ["replay", DEMO_CLIP, "--zmq", f"tcp://127.0.0.1:{free_port()}", "--wait", "0", "--loop"],
            "kfm replay:",
        ),
        "listen": (["listen", f"tcp://127.0.0.1:{free_port()}"], "kfm listen: subscribed"),
    }
    args, marker = base[mode]
    proc = subprocess.Popen([KFM, *map(str, args)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    said = PipeLines(proc.stderr)
    try:
        said.line_with(marker, TIMEOUT)
        t0 = time.monotonic()
        proc.send_signal(sig)
        proc.wait(TIMEOUT)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    rest = said.rest(30)
    print(f"{mode} {sig!r}: ended {elapsed:.2f} s after the signal")
    assert elapsed < 2.0, (mode, elapsed, rest)
    assert "Traceback" not in rest, rest


def test_replay_over_osc_refuses_a_skeleton_too_big_for_a_safe_datagram(tmp_path):
    n = 130  # the protocol's limit is 118 joints for a 1472-byte datagram
    body = "".join(f"JOINT j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n" for k in range(n))
    text = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n" + body + "}\n" * (n + 1)
    big = tmp_path / "big.bvh"
    big.write_text(text + "MOTION\nFrames: 1\nFrame Time: 0.01\n" + "0 " * (n + 3) + "\n")
    line = one_line_error(kfm("replay", big, "--osc", f"127.0.0.1:{free_port()}"))
    assert f"{big}: a frame of {n + 1} joints takes" in line and line.endswith("use --zmq")


def test_a_taken_port_names_the_likely_cause_and_the_flags_that_move_it():
    port = free_port()
    first = subprocess.Popen(
        [KFM, "monitor", "--zmq", f"127.0.0.1:{port}", "--events", "", "--stats-every", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    said = PipeLines(first.stderr)
    try:
        said.line_with("listening on", TIMEOUT)
        line = one_line_error(kfm("monitor", "--zmq", f"127.0.0.1:{port}", "--events", ""))
        assert line == (
            f"kfm: error: cannot listen on 127.0.0.1:{port}: it is in use, most likely by another kfm monitor; "
            "move this one with --zmq HOST:PORT and --events HOST:PORT (port 0 takes free ones and says which), "
            "or stop the other"
        )
    finally:
        first.terminate()
        first.wait(30)
        said.join(30)
