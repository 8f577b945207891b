"""Malformed wire messages, one of each class a peer was seen to send or could: the issue's list and more.

Shared by the decoder tests, the monitor soak and the fuzzers' seed corpus.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from replay import wire

FRAME_HEADER = {
    "v": 1,
    "type": "frame",
    "stream": "walk",
    "instance": 7,
    "seq": 3,
    "time": 0.025,
    "fps": 120.0,
    "skeleton_id": 99,
    "joints": 2,
}
END_HEADER = {"v": 1, "type": "end", "stream": "walk", "instance": 7, "seq": 3}
PAYLOAD = struct.pack("<6f", 0, 1, 0, 0, 2, 0)


def skeleton_header() -> dict:
    from replay.skeleton import Skeleton

    sk = Skeleton(
        ("hips", "head"), np.array([-1, 0]), np.array([[0.0, 0, 0], [0, 1.5, 0]]), ((), ()), np.array([False, True])
    )
    return wire.skeleton_header("walk", 7, sk, 120.0, "m", 1.0)


def _raw(text: str) -> bytes:
    return text.encode()


def _frame_with(key: str, literal: str) -> list[bytes]:
    h = json.dumps({**FRAME_HEADER, key: "@@"}).replace('"@@"', literal)
    return [b"mocap.frame.walk", _raw(h), PAYLOAD]


def _skeleton_with(key: str, literal: str) -> list[bytes]:
    h = json.dumps({**skeleton_header(), key: "@@"}).replace('"@@"', literal)
    return [b"mocap.skeleton.walk", _raw(h)]


def zmq_garbage() -> dict[str, list[bytes]]:
    """Named ZeroMQ messages that must each be one ProtocolError."""
    deep = "[" * 100_000 + "]" * 100_000
    out: dict[str, list[bytes]] = {}
    for key in ("instance", "seq", "skeleton_id", "joints"):
        out[f"frame {key} Infinity"] = _frame_with(key, "Infinity")
        out[f"frame {key} 1e400"] = _frame_with(key, "1e400")
        out[f"frame {key} 2**70"] = _frame_with(key, str(2**70))
        out[f"frame {key} negative"] = _frame_with(key, "-1")
        out[f"frame {key} string"] = _frame_with(key, '"3"')
        out[f"frame {key} float"] = _frame_with(key, "3.5")
    out["frame time NaN"] = _frame_with("time", "NaN")
    out["frame time 1e400"] = _frame_with("time", "1e400")
    out["frame time negative"] = _frame_with("time", "-1")
    out["frame stream empty"] = _frame_with("stream", '""')
    out["frame stream list"] = _frame_with("stream", "[1]")
    out["frame stream 10k chars"] = _frame_with("stream", json.dumps("w" * 10_000))
    out["frame payload nan"] = [
        b"mocap.frame.walk",
        _raw(json.dumps(FRAME_HEADER)),
        struct.pack("<6f", *[float("nan")] * 6),
    ]
    out["frame payload 3e38"] = [
        b"mocap.frame.walk",
        _raw(json.dumps(FRAME_HEADER)),
        struct.pack("<6f", 3e38, 0, 0, 0, 0, 0),
    ]
    out["frame payload short"] = [b"mocap.frame.walk", _raw(json.dumps(FRAME_HEADER)), PAYLOAD[:-1]]
    out["frame joints 0"] = _frame_with("joints", "0")
    out["frame two parts"] = [b"mocap.frame.walk", _raw(json.dumps(FRAME_HEADER))]
    out["frame four parts"] = [b"mocap.frame.walk", _raw(json.dumps(FRAME_HEADER)), PAYLOAD, b"x"]
    out["type is an object"] = [b"mocap.frame.walk", b'{"v":1,"type":{}}', PAYLOAD]
    out["type is a list"] = [b"mocap.frame.walk", b'{"v":1,"type":["frame"]}', PAYLOAD]
    out["version true"] = [b"mocap.frame.walk", b'{"v":true,"type":"frame"}', PAYLOAD]
    out["deeply nested JSON"] = [b"mocap.frame.walk", _raw(deep), PAYLOAD]
    out["deeply nested skeleton"] = [b"mocap.skeleton.walk", _raw('{"v":1,"type":"skeleton","names":' + deep + "}")]
    out["header over the limit"] = [b"mocap.frame.walk", _raw(json.dumps({**FRAME_HEADER, "pad": "x" * 5000})), PAYLOAD]
    out["header not utf-8"] = [b"mocap.frame.walk", b"\xff\xfe{}", PAYLOAD]
    out["header a number"] = [b"mocap.frame.walk", b"12", PAYLOAD]
    out["header huge integer"] = [b"mocap.frame.walk", b'{"v":1,"seq":' + b"9" * 5000 + b"}", PAYLOAD]
    out["one part"] = [b"mocap.frame.walk"]
    out["random bytes"] = [bytes(range(256)), bytes(range(255, -1, -1)), b"\0" * 24]
    out["end seq Infinity"] = [b"mocap.end.walk", _raw(json.dumps(END_HEADER).replace('"seq": 3', '"seq": Infinity'))]
    out["end instance 1e400"] = [
        b"mocap.end.walk",
        _raw(json.dumps(END_HEADER).replace('"instance": 7', '"instance": 1e400')),
    ]
    out["skeleton parent 2**70"] = _skeleton_with("parents", f"[-1, {2**70}]")
    out["skeleton parent after its joint"] = _skeleton_with("parents", "[-1, 1]")
    out["skeleton offset 2**1100"] = _skeleton_with("offsets", f"[[0, 0, 0], [0, {2**1100}, 0]]")
    out["skeleton offset NaN"] = _skeleton_with("offsets", "[[0, 0, 0], [0, NaN, 0]]")
    out["skeleton offsets ragged"] = _skeleton_with("offsets", "[[0, 0, 0], [0, 1]]")
    out["skeleton offsets strings"] = _skeleton_with("offsets", '[[0, 0, 0], [0, "1", 0]]')
    out["skeleton fps 1e7"] = _skeleton_with("fps", "1e7")
    out["skeleton fps 1e300"] = _skeleton_with("fps", "1e300")
    out["skeleton fps 0"] = _skeleton_with("fps", "0")
    out["skeleton fps string"] = _skeleton_with("fps", '"120"')
    out["skeleton metres_per_unit NaN"] = _skeleton_with("metres_per_unit", "NaN")
    out["skeleton metres_per_unit negative"] = _skeleton_with("metres_per_unit", "-0.01")
    out["skeleton names not unique"] = _skeleton_with("names", '["a", "a"]')
    out["skeleton names numbers"] = _skeleton_with("names", "[1, 2]")
    out["skeleton end_site ints"] = _skeleton_with("end_site", "[0, 1]")
    out["skeleton 5000 joints"] = _skeleton_with("names", json.dumps([f"j{k}" for k in range(5000)]))
    out["skeleton type mismatch topic"] = [b"mocap.skeleton.walk", _raw(json.dumps(FRAME_HEADER))]
    return out


def _osc_str(text: str) -> bytes:
    b = text.encode() + b"\0"
    return b + b"\0" * (-len(b) % 4)


def osc_garbage() -> dict[str, bytes]:
    """Named OSC datagrams that must each be one ProtocolError."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    def msg(address: str, *args: tuple[str, object]) -> bytes:
        b = OscMessageBuilder(address)
        for typ, value in args:
            b.add_arg(value, typ)
        return b.build().dgram

    blob = PAYLOAD
    deep = "[" * 50_000
    text = json.dumps(skeleton_header(), separators=(",", ":"))
    return {
        "frame seq negative": msg(
            "/mocap/frame", ("s", "walk"), ("i", -1), ("f", 0.0), ("b", blob), ("i", 7), ("i", 99)
        ),
        "frame time nan": msg(
            "/mocap/frame", ("s", "walk"), ("i", 1), ("f", float("nan")), ("b", blob), ("i", 7), ("i", 99)
        ),
        "frame instance negative": msg(
            "/mocap/frame", ("s", "walk"), ("i", 1), ("f", 0.0), ("b", blob), ("i", -7), ("i", 99)
        ),
        "frame blob 13 bytes": msg(
            "/mocap/frame", ("s", "walk"), ("i", 1), ("f", 0.0), ("b", blob + b"x"), ("i", 7), ("i", 99)
        ),
        "frame blob empty": (
            _osc_str("/mocap/frame") + _osc_str(",sifbii") + _osc_str("walk") + struct.pack(">ifiii", 1, 0.0, 0, 7, 99)
        ),
        "frame blob inf": msg(
            "/mocap/frame",
            ("s", "walk"),
            ("i", 1),
            ("f", 0.0),
            ("b", struct.pack("<6f", float("inf"), 0, 0, 0, 0, 0)),
            ("i", 7),
            ("i", 99),
        ),
        "frame stream empty": msg("/mocap/frame", ("s", ""), ("i", 1), ("f", 0.0), ("b", blob), ("i", 7), ("i", 99)),
        "frame wrong types": msg(
            "/mocap/frame", ("s", "walk"), ("f", 1.0), ("f", 0.0), ("b", blob), ("i", 7), ("i", 99)
        ),
        "end seq negative": msg("/mocap/end", ("s", "walk"), ("i", 7), ("i", -3)),
        "skeleton part out of range": msg(
            "/mocap/skeleton", ("s", "walk"), ("i", 7), ("i", 1), ("i", 3), ("i", 2), ("s", "{}")
        ),
        "skeleton deeply nested": msg(
            "/mocap/skeleton", ("s", "walk"), ("i", 7), ("i", 1), ("i", 0), ("i", 1), ("s", deep)
        ),
        "skeleton fps 1e7": msg(
            "/mocap/skeleton",
            ("s", "walk"),
            ("i", 7),
            ("i", 1),
            ("i", 0),
            ("i", 1),
            ("s", text.replace('"fps":120.0', '"fps":1e7')),
        ),
        "skeleton not json": msg("/mocap/skeleton", ("s", "walk"), ("i", 7), ("i", 1), ("i", 0), ("i", 1), ("s", "{")),
        "unknown address": msg("/mocap/frames", ("s", "walk")),
        "truncated": msg("/mocap/frame", ("s", "walk"), ("i", 1), ("f", 0.0), ("b", blob), ("i", 7), ("i", 99))[:-6],
        "not OSC": b"\xff" * 60,
        "empty": b"",
        "type tag string cut": b"/mocap/frame\0\0\0\0,sifbii",
    }
