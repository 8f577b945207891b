"""Lab Streaming Layer in and out with the real liblsl (pylsl), every packet on this machine: the
configuration that keeps them there, replay -> monitor, a foreign position stream, the marker stream."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import LSL_CONFIG

pylsl = pytest.importorskip("pylsl", reason="pylsl (liblsl) is in the test extra")

from replay import load_motion  # noqa: E402
from replay.data import DEMO_CLIP  # noqa: E402
from replay.playback import LslSender, Replayer  # noqa: E402
from replay.skeleton import Skeleton  # noqa: E402
from replay.wire import ProtocolError  # noqa: E402
from replay.wire.lsl import describe, match_channels, read_channels, read_skeleton  # noqa: E402
from stream import KeyframeProcessor  # noqa: E402
from stream.loop import LoopConfig, ServingThread  # noqa: E402
from stream.sinks import LslMarkersConfig, RecorderConfig  # noqa: E402
from stream.sources import LslConfig  # noqa: E402

TIMEOUT = 60.0


@pytest.fixture(scope="module")
def walk():
    return load_motion(DEMO_CLIP)


def unique(name: str) -> str:
    """A stream name no other test (or run) uses."""
    return f"kfm-test-{name}-{os.getpid()}-{time.monotonic_ns()}"


def test_liblsl_loads_the_tests_configuration_and_opens_no_ipv6_socket():
    assert os.environ["LSLAPICFG"] == str(LSL_CONFIG)
    code = (
        "import os, pylsl; info = pylsl.StreamInfo('probe', 'MoCap', 3, 120, 'float32', 'probe');"
        "out = pylsl.StreamOutlet(info); found = pylsl.resolve_byprop('source_id', 'probe', timeout=5);"
        "print(len(found), len(open('/proc/self/net/udp6').read().splitlines()) - 1)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert f"Configuration loaded from {LSL_CONFIG}" in r.stderr, r.stderr  # liblsl says which file it read
    found, udp6 = map(int, r.stdout.split())
    assert found == 1 and udp6 == 0  # resolved through the known peer (localhost), IPv6 off


def test_the_description_holds_the_skeleton_and_the_mocap_channel_labels(walk):
    info = pylsl.StreamInfo("d", "MoCap", 3 * walk.skeleton.n_joints, walk.fps, "float32", "d")
    describe(info.desc(), walk.skeleton, walk.metres_per_unit)
    back = read_skeleton(info.desc(), info.channel_count())
    assert back.names == walk.skeleton.names and np.array_equal(back.parents, walk.skeleton.parents)
    np.testing.assert_array_equal(back.offsets, walk.skeleton.offsets * walk.metres_per_unit)  # exact: repr floats
    assert np.array_equal(back.end_site, walk.skeleton.end_site)
    channels = read_channels(info.desc())
    assert channels[:3] == [
        ("root_X", "root", "PositionX"),
        ("root_Y", "root", "PositionY"),
        ("root_Z", "root", "PositionZ"),
    ]
    with pytest.raises(ProtocolError, match="36 joints, the stream 9 channels"):
        read_skeleton(info.desc(), 9)


def test_channels_match_joints_by_marker_or_label_and_missing_joints_are_named(walk):
    sk = walk.skeleton
    labels = [(f"{n.upper()}.{a.lower()}", "", "") for n in sk.names for a in "XYZ"][::-1]  # shuffled, other case
    columns = match_channels(labels, sk)
    assert columns.shape == (sk.n_joints, 3) and labels[columns[0, 0]][0] == "ROOT.x"
    some = [(f"{n}_{a}", "", "") for n in sk.names[:5] for a in "XYZ"]
    with pytest.raises(
        ValueError,
        match=r"no x, y and z channels for 31 of the skeleton's joints: upperneck, head, head_End, lclavicle, "
        r"lhumerus and 26 more",
    ):
        match_channels(some, Skeleton(sk.names, sk.parents, sk.offsets, sk.channels, sk.end_site))


def _serve(source: LslConfig, sinks=(), until_end: bool = True) -> tuple[ServingThread, list, list]:
    events: list = []
    notes: list[str] = []
    loop = LoopConfig(until_end=until_end, stats_every=0)
    serving = ServingThread(sources=[source], sinks=sinks, loop=loop, also=events.extend, log=notes.append)
    serving.start(TIMEOUT)
    return serving, events, notes


def _same(events, expected) -> None:
    strip = lambda es: [  # noqa: E731
        {k: v for k, v in e.to_json().items() if k not in ("latency_ms", "stream", "instance")} for e in es
    ]
    assert len(expected) >= 5 and strip(events) == strip(expected)


def test_replay_to_monitor_over_lsl_gives_the_keyframes_of_the_clip_in_metres(walk):
    name = unique("replay")
    serving, events, notes = _serve(LslConfig(name))
    sender = LslSender(walk, name)
    assert sender.wait_for_subscriber(TIMEOUT), "the monitor did not open an inlet"
    Replayer(walk, sender, stream=name, speed=4.0).run()
    # LSL has no end message: the outlet stays until the monitor has every frame, then its silence ends the stream
    assert serving.wait_until(lambda m: m.counts.frames == walk.n_frames, TIMEOUT), notes
    sender.close(linger=0)
    assert serving.join(TIMEOUT), "the monitor did not see the stream end"
    serving.stop()
    c = serving.monitor.counts
    assert c.frames == walk.n_frames and c.gaps == 0 and c.decode_errors == 0 and c.ended == 1, notes
    sk = walk.skeleton
    metres = Skeleton(sk.names, sk.parents, sk.offsets * walk.metres_per_unit, sk.channels, sk.end_site)
    direct = KeyframeProcessor(metres, walk.fps, name)
    positions = (walk.positions * walk.metres_per_unit).astype(np.float32)
    _same(events, direct.learn_many(positions) + direct.flush())


def test_a_foreign_position_stream_takes_the_skeleton_named_on_the_command_line(walk, tmp_path):
    """An outlet like a mocap system's: position channels only, labelled by joint, no hierarchy; end sites
    have no channels (markers sit on joints)."""
    name = unique("foreign")
    sk = walk.skeleton
    joints = [j for j in range(sk.n_joints) if not sk.end_site[j]][::-1]  # its own order
    info = pylsl.StreamInfo(name, "MoCap", 3 * len(joints), walk.fps, "float32", name)
    channels = info.desc().append_child("channels")
    for j in joints:
        for a in "XYZ":
            c = channels.append_child("channel")
            c.append_child_value("label", f"{sk.names[j]}_{a}")
            c.append_child_value("type", f"Position{a}")
            c.append_child_value("unit", "meters")
    serving, events, notes = _serve(LslConfig(name, str(DEMO_CLIP)))
    outlet = pylsl.StreamOutlet(info)
    assert outlet.wait_for_consumers(TIMEOUT)
    metres = (walk.positions * walk.metres_per_unit).astype(np.float32)
    samples = metres[:, joints].reshape(walk.n_frames, -1)
    for i in range(0, walk.n_frames, 8):
        outlet.push_chunk(samples[i : i + 8].tolist())
        time.sleep(8 / (4 * walk.fps))  # a stage at four times the clip's pace, not a synchronisation
    assert serving.wait_until(lambda m: m.counts.frames == walk.n_frames, TIMEOUT), notes
    del outlet
    assert serving.join(TIMEOUT), "the monitor did not see the stream end"
    serving.stop()
    assert serving.monitor.counts.frames == walk.n_frames and serving.monitor.counts.decode_errors == 0, notes
    keep = ~sk.end_site
    index = np.cumsum(keep) - 1
    reduced = Skeleton(
        tuple(n for n, k in zip(sk.names, keep) if k),
        np.array([index[p] if p >= 0 else -1 for p in sk.parents[keep]]),
        sk.offsets[keep] * walk.metres_per_unit,
        tuple(() for _ in range(keep.sum())),
        sk.end_site[keep],
    )
    direct = KeyframeProcessor(reduced, walk.fps, name)
    _same(events, direct.learn_many(metres[:, keep]) + direct.flush())


def test_a_stream_without_a_skeleton_and_samples_with_nan_are_one_line_each_and_the_monitor_goes_on(walk):
    bare, good = unique("bare"), unique("good")
    serving, events, notes = _serve(LslConfig(), until_end=False)
    counts = serving.monitor.counts
    try:
        # 7 channels and no <skeleton>: refused on one line, nothing else taken from it
        outlet = pylsl.StreamOutlet(pylsl.StreamInfo(bare, "MoCap", 7, 120.0, "float32", bare))
        assert serving.wait_until(lambda m: counts.decode_errors == 1, TIMEOUT), notes
        assert any(
            f"{bare}': 7 channels and no skeleton in its description; name one with --skeleton" in n for n in notes
        )
        # a described stream with a NaN sample among good ones: that sample counted and left out
        info = pylsl.StreamInfo(good, "MoCap", 3 * walk.skeleton.n_joints, walk.fps, "float32", good)
        describe(info.desc(), walk.skeleton, walk.metres_per_unit)
        described = pylsl.StreamOutlet(info)
        assert described.wait_for_consumers(TIMEOUT)
        metres = (walk.positions * walk.metres_per_unit).reshape(walk.n_frames, -1)
        broken = metres[10].copy()
        broken[4] = np.nan
        described.push_chunk([*metres[:10].tolist(), broken.tolist(), *metres[11:21].tolist()])
        # (its own frames: this monitor takes every MoCap stream, another test's too when they run side by side)
        took = lambda m: good in m.streams and m.streams[good].frames == 20  # noqa: E731
        assert serving.wait_until(lambda m: took(m) and counts.decode_errors == 2, TIMEOUT), (counts, notes)
        assert any("1 samples with NaN or inf, not used" in n for n in notes), notes
    finally:
        serving.stop()
    del outlet, described


def test_keyframe_markers_carry_the_lsl_time_of_their_key_frame(walk):
    name, markers = unique("timed"), unique("markers")
    # until_end off: the marker outlet must stay up while the test reads it
    serving, events, notes = _serve(LslConfig(name), [LslMarkersConfig(markers)], until_end=False)
    found = pylsl.resolve_byprop("name", markers, timeout=TIMEOUT)
    assert found, "no marker stream"
    inlet = pylsl.StreamInlet(found[0], processing_flags=pylsl.proc_clocksync)
    inlet.open_stream(TIMEOUT)
    info = pylsl.StreamInfo(name, "MoCap", 3 * walk.skeleton.n_joints, walk.fps, "float32", name)
    describe(info.desc(), walk.skeleton, walk.metres_per_unit)
    outlet = pylsl.StreamOutlet(info)
    assert outlet.wait_for_consumers(TIMEOUT)
    metres = (walk.positions * walk.metres_per_unit).reshape(walk.n_frames, -1)
    stamps = []
    t0 = pylsl.local_clock()
    for i in range(walk.n_frames):
        stamp = t0 + i / (4 * walk.fps)  # the frame's time, on the LSL clock, given with the sample
        time.sleep(max(0.0, stamp - pylsl.local_clock()))  # the stage's pace, not a synchronisation
        outlet.push_sample(metres[i].tolist(), stamp)
        stamps.append(stamp)
    del outlet
    assert serving.wait_until(lambda m: m.counts.ended == 1, TIMEOUT), "the monitor did not see the stream end"
    got = []
    deadline = time.monotonic() + 10
    while len(got) < len(events) and time.monotonic() < deadline:
        sample, ts = inlet.pull_sample(timeout=1.0)
        if sample is not None:
            got.append((json.loads(sample[0]), ts))
    serving.stop()
    assert len(events) >= 5 and len(got) == len(events)
    for doc, ts in got:
        assert doc["stream"] == name
        # the marker's time is its key frame's sample time, not the time of the event (up to a second later)
        assert ts == pytest.approx(stamps[doc["seq"]], abs=2e-3), (doc["seq"], ts - stamps[doc["seq"]])


def test_the_cli_replays_over_lsl_into_the_monitor_and_liblsl_says_nothing_of_its_own(walk, tmp_path):
    # a user's configuration that sets no log level (the tests' own, less its [log] section): liblsl
    # then prints none of its INFO and ERR lines (a stream that ends: "Stream transmission broke off")
    own = tmp_path / "lsl_api.cfg"
    own.write_text(LSL_CONFIG.read_text().split("[log]")[0])
    env = {**os.environ, "LSLAPICFG": str(own)}
    name = unique("cli")
    kfm = [sys.executable, "-m", "stream.cli"]
    monitor = subprocess.Popen(
        [*kfm, "monitor", "--lsl", name, "--events", "", "--until-end", "--print-events", "--stats-every", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        r = subprocess.run(
            [*kfm, "replay", str(DEMO_CLIP), "--lsl", name, "--speed", "4", "--wait", "30"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
            env=env,
        )
        assert r.returncode == 0, r.stderr
        out, err = monitor.communicate(timeout=TIMEOUT)
    finally:
        monitor.kill()
    events = [json.loads(line) for line in out.splitlines()]
    assert len(events) >= 5 and {e["stream"] for e in events} == {name}
    assert "frames 471" in err and "ended 1" in err, err
    for text in (err, r.stderr):  # only the commands' own lines
        assert all(line.startswith("kfm") for line in text.splitlines()), text


def test_an_lsl_stream_is_recorded_as_it_comes_and_reads_back(walk, tmp_path):
    from replay import read_bvh

    name = unique("rec")
    serving, events, notes = _serve(LslConfig(name), [RecorderConfig(str(tmp_path))])
    sender = LslSender(walk, name)
    assert sender.wait_for_subscriber(TIMEOUT)
    Replayer(walk, sender, stream=name, speed=4.0).run()
    sender.close()
    assert serving.join(TIMEOUT), "the monitor did not see the stream end"
    serving.stop()
    m = read_bvh(tmp_path / f"{name}.bvh")
    back = m.positions[:, [m.skeleton.index(n) for n in walk.skeleton.names]]
    np.testing.assert_allclose(back, walk.positions * walk.metres_per_unit, atol=1e-5)  # metres, 6 decimals
    keys = [json.loads(x) for x in (tmp_path / f"{name}.keys.jsonl").read_text().splitlines()]
    assert keys == [e.to_json() for e in events] and len(keys) >= 5


def test_the_decoder_turns_a_streams_info_and_samples_into_messages_without_a_socket(walk):
    """The sans-IO half: a stream's info (no outlet, no network) gives its skeleton message, its
    samples the frames, a NaN sample one ProtocolError before them; the end names the last frame."""
    from replay.wire.lsl import LslDecoder
    from replay.wire.messages import FrameMessage

    info = pylsl.StreamInfo("walk", "MoCap", 3 * walk.skeleton.n_joints, walk.fps, "float32", "uid-1")
    describe(info.desc(), walk.skeleton, walk.metres_per_unit)
    decoder = LslDecoder(info.name(), info.channel_count(), info.nominal_srate(), info.desc(), info.uid())
    assert decoder.skeleton.skeleton.names == walk.skeleton.names and decoder.skeleton.fps == walk.fps
    metres = (walk.positions * walk.metres_per_unit).reshape(walk.n_frames, -1)
    samples = metres[:5].copy()
    samples[2, 4] = np.nan
    out = decoder.feed(samples, np.arange(5) * 0.01 + 7.0)
    assert isinstance(out[0][0], ProtocolError) and "1 samples with NaN or inf" in str(out[0][0])
    frames = [m for m, _ in out[1:]]
    assert all(isinstance(f, FrameMessage) for f in frames) and [f.seq for f in frames] == [0, 1, 2, 3]
    assert [t for _, t in out[1:]] == [7.0, 7.01, 7.03, 7.04] and [f.time for f in frames] == [7.0, 7.01, 7.03, 7.04]
    np.testing.assert_allclose(frames[2].positions, metres[3].reshape(-1, 3), atol=1e-6)
    assert decoder.end().seq == 3
    with pytest.raises(ProtocolError, match="no skeleton in its description"):
        bare = pylsl.StreamInfo("bare", "MoCap", 7, 120.0, "float32", "uid-2")
        LslDecoder(bare.name(), 7, 120.0, bare.desc(), bare.uid())
    with pytest.raises(ProtocolError, match="mocap needs a regular one"):
        LslDecoder("irregular", 7, 0.0, bare.desc(), "uid-3", irregular=pylsl.IRREGULAR_RATE)
