"""``kfm export FILE -o OUT.glb``: the motion keyed at its keyframes, as glTF for Blender, engines and browsers."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from replay.formats.reading import decode_text
from stream.cli.common import UsageError, add_count_args, add_motion_args, key_count, load, method_name, note_once
from stream.live.events import event_kind

__all__ = ["add_parser", "keys_from_file", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from stream.methods import REGISTRY

    p = sub.add_parser(
        "export",
        help="a keyed glTF (.glb or .gltf) of a motion file: its keyframes, for animation tools",
        description="Write the skeleton as glTF nodes and one animation sampled at the keyframes only "
        "(LINEAR: rotations slerped), which every glTF tool plays as the motion rebuilt from its keys.",
    )
    add_motion_args(p)
    p.add_argument("-o", "--output", required=True, metavar="OUT.glb", help="the file to write (.glb or .gltf)")
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--keys",
        metavar="KEYS",
        help="keyframes from kfm extract --json, kfm evaluate --json (with --method) or a recorded .keys.jsonl",
    )
    which.add_argument("--all-frames", action="store_true", help="every frame: the dense motion, for comparison")
    p.add_argument(
        "--method",
        type=method_name,
        metavar="NAME",
        help=f"the method that picks the keyframes, one of {', '.join(REGISTRY)} (default optimal); with --keys "
        "from kfm evaluate --json, whose keys to take",
    )
    p.add_argument(
        "--ends",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="key the first and last frame too, so the animation spans the whole clip (default on: the "
        "optimum is then placed for the frames between; --no-ends: the keys alone)",
    )
    p.add_argument("--selector", type=method_name, dest="selector", help=argparse.SUPPRESS)  # the earlier --method
    add_count_args(p)
    p.set_defaults(run=run)


def _check(keys: list, n_frames: int, where: str) -> np.ndarray:
    if not keys:
        raise UsageError(f"{where}: no keyframes")
    if not all(type(k) is int for k in keys):
        raise UsageError(f"{where}: keyframes must be whole frame numbers")
    array = np.array(keys, dtype=np.intp)
    if array.min() < 0 or array.max() >= n_frames:
        bad = int(array[(array < 0) | (array >= n_frames)][0])
        raise UsageError(f"{where}: keyframe {bad} is outside the motion's {n_frames} frames")
    if np.any(np.diff(array) <= 0):
        i = int(np.flatnonzero(np.diff(array) <= 0)[0])
        what = "repeated" if array[i] == array[i + 1] else "out of order"
        raise UsageError(f"{where}: keyframe {int(array[i + 1])} is {what} (keys must be sorted and distinct)")
    return array


def keys_from_file(path: str, motion_file: str, n_frames: int, method: str | None = None) -> np.ndarray:
    """The keyframes a file holds, checked against the motion (UsageError naming the problem)."""
    try:
        text = decode_text(Path(path).read_bytes())
    except OSError as e:
        raise UsageError(f"{path}: {getattr(e, 'strerror', None) or e}") from None
    if path.endswith(".jsonl"):
        keys = []
        for number, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            # only the key's frame is needed: a kfm listen capture leaves out the poses, a file
            # written by hand may hold nothing but seq; its candidates and retractions are not keys
            try:
                doc = json.loads(line)
                if event_kind(doc) == "keyframe":
                    keys.append(doc["seq"])
            except (ValueError, KeyError, TypeError, AttributeError):
                raise UsageError(f"{path}:{number}: not a keyframe event (a JSON object with a seq)") from None
        return _check(keys, n_frames, path)
    try:
        doc = json.loads(text)
    except ValueError as e:
        raise UsageError(f"{path}: not JSON: {e}") from None
    if isinstance(doc, dict) and "keyframes" in doc:  # kfm extract --json
        if doc.get("frames") != n_frames:
            raise UsageError(f"{path}: keyframes of a {doc.get('frames')}-frame motion; {motion_file} has {n_frames}")
        # "seq" (kfm extract before: "index")
        keys = [k.get("seq", k.get("index")) for k in doc["keyframes"] if isinstance(k, dict)]
        return _check(keys, n_frames, path)
    if isinstance(doc, dict) and "clips" in doc:  # kfm evaluate --json
        name = Path(motion_file).name
        clips = [c for c in doc["clips"] if isinstance(c, dict) and Path(str(c.get("file", ""))).name == name]
        if not clips:
            raise UsageError(f"{path}: no clip named {name} in this evaluation")
        clip = clips[0]
        if clip.get("frames") != n_frames:
            raise UsageError(f"{path}: its {name} has {clip.get('frames')} frames; {motion_file} has {n_frames}")
        from stream.methods import ALIASES

        method = method or "optimal"
        names = [method] + [old for old, new in ALIASES.items() if new == method]  # an evaluation from before
        result = next((clip["methods"][n] for n in names if n in clip.get("methods", {})), None)
        if not isinstance(result, dict) or "frames" not in result:
            raise UsageError(f"{path}: no keys of method {method!r} for {name}")
        return _check(result["frames"], n_frames, path)
    raise UsageError(f"{path}: not keyframes from kfm extract, kfm evaluate or a .keys.jsonl recording")


def run(args: argparse.Namespace) -> int:
    import time

    from replay.formats.gltf import write_gltf
    from stream.methods import pick_keys, with_ends

    m = load(args)
    out = Path(args.output)
    if out.suffix.lower() not in (".glb", ".gltf"):
        raise UsageError(f"{out}: the output must end in .glb or .gltf")
    if args.selector is not None:
        note_once("--selector NAME is now --method NAME (kfm monitor's --selector names the live selector)")
        args.method = args.method or args.selector
    if (args.k is not None or args.ratio is not None) and (args.keys or args.all_frames):
        raise UsageError("-k and --ratio are for the keys a --method picks, not for --keys or --all-frames")
    if args.method and args.all_frames:
        raise UsageError("--method picks keyframes; --all-frames keys every frame")
    t0 = time.perf_counter()
    if args.all_frames:
        keys, how = np.arange(m.n_frames), "every frame"
    elif args.keys:
        keys, how = keys_from_file(args.keys, args.file, m.n_frames, args.method), f"the keys of {args.keys}"
        if args.ends:
            keys, how = with_ends(keys, m.n_frames), how + " and the two ends"
    else:
        name = args.method or "optimal"
        k = key_count(args, m.n_frames, args.file)
        joints = np.flatnonzero(~m.skeleton.end_site)
        try:
            keys = pick_keys(name, m, k, joints, ends=args.ends)
        except ValueError as e:
            raise UsageError(f"{args.file}: {e}") from None
        how = f"{name}'s keys" + (" with the first and last frame" if args.ends else "")
    size = write_gltf(out, m, keys)
    print(
        f"kfm export: {out} ({size:,} bytes): {len(keys)} keys of {m.n_frames} frames, {how}, "
        f"in {time.perf_counter() - t0:.2f} s",
        file=sys.stderr,
    )
    return 0
