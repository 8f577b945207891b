"""Biovision BVH: read a file into a :class:`~replay.skeleton.Motion`, write one back.

The reader follows the format, not one exporter:

- any whitespace (tabs, trailing spaces) and line ends (LF, CRLF, CR);
  keywords in any case; braces on their own line or after the keyword;
- any channel subset and order per joint (``CHANNELS 6`` on non-root joints,
  rotation orders mixed within one file); rotations are intrinsic in channel
  order (``Zrotation Xrotation Yrotation`` is ``Rz @ Rx @ Ry``);
- position channels give the joint's local translation and replace the
  OFFSET on their axes (as for the root, whose OFFSET is often the first
  frame's position);
- ``Frame Time: .0083333``-style numbers; a frame rate within 0.01% of a
  whole number is taken as that number (the file rounds the frame time);
- ``End Site`` blocks become end-site joints named ``<parent>_End``.

Every problem raises :class:`~replay.errors.MocapFormatError` with the line.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.formats.reading import ascii_float, ascii_int, motion_from_local, number_problem, read_text
from replay.kinematics import IDENTITY_QUAT, euler_components, quat_to_euler
from replay.limits import MAX_JOINTS, check_size, fps_problem, within_bounds
from replay.skeleton import Motion, Skeleton

__all__ = ["bvh_hierarchy", "file_columns", "parse_bvh", "read_bvh", "write_bvh"]

_CHANNEL = re.compile(r"^([XYZ])(position|rotation)$", re.IGNORECASE)


def read_bvh(path: str | os.PathLike, fps: float | None = None) -> Motion:
    """Read a BVH file. ``fps`` overrides the file's ``Frame Time``."""
    return parse_bvh(read_text(path), str(path), fps=fps)


class _Tokens:
    """Whitespace tokens of the hierarchy with their line numbers."""

    def __init__(self, lines: list[str], path: str) -> None:
        self.lines = lines
        self.path = path
        self.items: list[tuple[int, str]] = []
        self.motion_line: int | None = None  # index into lines of the MOTION keyword
        for i, line in enumerate(lines):
            words = line.split()
            if words and words[0].upper() == "MOTION":
                self.motion_line = i
                break
            self.items.extend((i + 1, w) for w in words)
        self.pos = 0

    def error(self, reason: str, line: int | None = None) -> MocapFormatError:
        if line is None:
            line = self.items[self.pos][0] if self.pos < len(self.items) else len(self.lines)
        return MocapFormatError(self.path, reason, line)

    def peek(self) -> str | None:
        return self.items[self.pos][1] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[int, str]:
        if self.pos >= len(self.items):
            where = "before MOTION" if self.motion_line is not None else "at end of file"
            raise self.error(f"expected {what} {where}")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        line, tok = self.next(repr(word))
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        line, tok = self.next(what)
        x = ascii_float(tok)
        if x is None:
            raise self.error(f"{what}: {number_problem(tok)}", line)
        return x

    def name(self) -> str:
        """A joint name: the rest of its line, without a trailing ``{``."""
        line, first = self.next("a joint name")
        parts = [first]
        while self.pos < len(self.items) and self.items[self.pos][0] == line and self.items[self.pos][1] != "{":
            parts.append(self.items[self.pos][1])
            self.pos += 1
        if first == "{":
            raise self.error("missing joint name", line)
        return " ".join(parts)


class _Joints:
    """The joints of a hierarchy as it is read, in file order (a joint's parent comes before it)."""

    def __init__(self, tok: _Tokens) -> None:
        self.tok = tok
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float]] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_site: list[bool] = []
        self.taken: set[str] = set()

    def open(self, parent: int, is_end: bool, name: str) -> int:
        """Read a joint's header (through its CHANNELS); its children follow. Its index."""
        tok = self.tok
        index = len(self.names)
        if index == MAX_JOINTS:
            raise tok.error(f"more than {MAX_JOINTS} joints")
        self.names.append(name)
        self.parents.append(parent)
        self.taken.add(name)
        tok.expect("{")
        tok.expect("OFFSET")
        self.offsets.append([tok.number("OFFSET") for _ in range(3)])
        self.channels.append(() if is_end else _channels(tok, name))
        self.end_site.append(is_end)
        return index

    def child(self, index: int, line: int, word: str) -> int:
        """The child that ``word`` (on ``line``) opens inside joint ``index``: a JOINT or an End Site."""
        tok, name = self.tok, self.names[index]
        key = word.upper()
        if self.end_site[index]:
            raise tok.error(f"End Site of {self.names[self.parents[index]]!r}: expected '}}', found {word!r}", line)
        if key == "JOINT":
            joint_name = tok.name()
            if joint_name in self.taken:
                raise tok.error(f"joint name {joint_name!r} appears twice", line)
            return self.open(index, False, joint_name)
        if key == "END":
            if (tok.peek() or "").upper() == "SITE":
                tok.next("Site")
            base = f"{name}_End"
            end_name, n = base, 1
            while end_name in self.taken:
                n += 1
                end_name = f"{base}{n}"
            return self.open(index, True, end_name)
        raise tok.error(f"joint {name!r}: expected JOINT, End Site or '}}', found {word!r}", line)


def _channels(tok: _Tokens, name: str) -> tuple[str, ...]:
    """A joint's ``CHANNELS n c1 .. cn``: the names, each as ``Xposition`` or ``Zrotation``."""
    line, word = tok.next("CHANNELS")
    if word.upper() != "CHANNELS":
        raise tok.error(f"expected 'CHANNELS' for joint {name!r}, found {word!r}", line)
    line, count = tok.next("a channel count")
    n = ascii_int(count)
    if n is None or n > 6:
        raise tok.error(f"channel count must be a whole number from 0 to 6, not {count!r}", line)
    found = []
    for _ in range(n):
        line, c = tok.next("a channel name")
        m = _CHANNEL.match(c)
        if not m:
            raise tok.error(f"joint {name!r}: unknown channel {c!r} (CHANNELS says {count})", line)
        found.append(m.group(1).upper() + m.group(2).lower())
    if len(set(found)) != len(found):
        raise tok.error(f"joint {name!r}: repeated channel", line)
    return tuple(found)


def _parse_hierarchy(tok: _Tokens):
    """``HIERARCHY`` through the root's closing brace: (names, parents, offsets, channels, end_site)."""
    tok.expect("HIERARCHY")
    line, word = tok.next("ROOT")
    if word.upper() != "ROOT":
        raise tok.error(f"expected 'ROOT', found {word!r}", line)
    joints = _Joints(tok)
    # an explicit stack of open joints, so that nesting depth is bounded by the file, not by Python's stack
    stack = [joints.open(-1, False, tok.name())]
    while stack:
        line, word = tok.next("'}'")
        if word == "}":
            stack.pop()
        else:
            stack.append(joints.child(stack[-1], line, word))
    if tok.peek() is not None:
        line, word = tok.next("")
        if word.upper() == "ROOT":
            raise tok.error("more than one ROOT is not supported", line)
        raise tok.error(f"unexpected {word!r} after the hierarchy", line)
    return joints.names, joints.parents, joints.offsets, joints.channels, joints.end_site


def _motion_header(lines: list[str], start: int, path: str) -> tuple[int, float, int, int]:
    """Frame count, frame time, the index of the first data line and the line number of ``Frames:``."""
    values: dict[str, tuple[int, str]] = {}
    i = start + 1
    for key in ("frames", "frame time"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise MocapFormatError(path, f"missing '{key.title()}:' after MOTION", len(lines))
        label, _, value = lines[i].partition(":")
        if " ".join(label.split()).lower() != key or not value.strip():
            raise MocapFormatError(path, f"expected '{key.title()}: <value>', found {lines[i].strip()!r}", i + 1)
        values[key] = (i + 1, value.strip())
        i += 1
    frames_line, text = values["frames"]
    frames = ascii_int(text)
    if frames is None:
        raise MocapFormatError(path, f"Frames must be a whole number, not {text!r}", frames_line)
    line, frame_time = values["frame time"]
    dt = ascii_float(frame_time)
    if dt is None:
        raise MocapFormatError(path, f"Frame Time: {number_problem(frame_time)}", line)
    if not dt > 0:
        raise MocapFormatError(path, f"Frame Time must be positive, not {frame_time!r}", line)
    problem = fps_problem(1.0 / dt)
    if problem:
        raise MocapFormatError(path, f"Frame Time {frame_time}: {problem}", line)
    return frames, dt, i, frames_line


def _find_bad_line(lines: list[str], first: int, width: int, path: str) -> MocapFormatError:
    """The slow path after the fast parse failed: name the first bad data line."""
    for i in range(first, len(lines)):
        words = lines[i].split()
        if not words:
            continue
        if len(words) != width:
            hint = " (truncated?)" if len(words) < width and i == len(lines) - 1 else ""
            return MocapFormatError(path, f"expected {width} channel values, found {len(words)}{hint}", i + 1)
        for w in words:
            if ascii_float(w) is None:
                return MocapFormatError(path, number_problem(w), i + 1)
    return MocapFormatError(path, "unreadable motion data", first + 1)


def _parse_values(lines: list[str], first: int, width: int, frames: int, path: str, frames_line: int) -> NDArray:
    data = lines[first:]
    # every frame is one line: a count beyond the lines there are is an error before anything is allocated
    rows = sum(1 for line in data if line.strip())
    if rows != frames:
        state = "truncated: " if rows < frames else ""
        raise MocapFormatError(path, f"{state}Frames says {frames}, the file has {rows} frames of data", frames_line)
    if width == 0:
        raise MocapFormatError(path, "no joint has channels (CHANNELS 0 everywhere): the file holds no motion", first)
    try:
        values = np.loadtxt(data, dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        raise _find_bad_line(lines, first, width, path) from None
    if values.size == 0:
        values = values.reshape(0, width)
    if values.shape[1] != width:
        raise _find_bad_line(lines, first, width, path)
    ok = within_bounds(values)
    if not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        nonblank = [i for i, s in enumerate(data) if s.strip()]
        words = data[nonblank[row]].split()
        bad = next((w for w in words if ascii_float(w) is None), words[0])
        raise MocapFormatError(path, number_problem(bad), first + nonblank[row] + 1)
    return values


def parse_bvh(text: str, path: str = "<string>", fps: float | None = None) -> Motion:
    """Parse BVH text. ``path`` is only used in error messages and ``Motion.source``.

    Bounds (:mod:`replay.limits`): every number ASCII decimal, finite, within
    1e9; the frame rate from 0.1 to 10,000 Hz; ``Frames`` equal to the data
    lines there are; frames x joints bounded by the text's length.
    """
    lines = text.splitlines()
    tok = _Tokens(lines, path)
    if not tok.items:
        raise MocapFormatError(path, "empty file, expected HIERARCHY", 1)
    names, parents, offsets, channels, end_site = _parse_hierarchy(tok)
    if tok.motion_line is None:
        raise MocapFormatError(path, "no MOTION section", len(lines))
    frames, dt, first, frames_line = _motion_header(lines, tok.motion_line, path)
    width = sum(len(c) for c in channels)
    values = _parse_values(lines, first, width, frames, path, frames_line)
    check_size(path, frames, len(names), len(text), first)
    skeleton = Skeleton(tuple(names), np.array(parents), np.array(offsets), tuple(channels), np.array(end_site))
    translations, rotations = channels_to_local(skeleton, values)
    return motion_from_local(skeleton, translations, rotations, fps if fps else _frame_rate(dt), path)


def _frame_rate(frame_time: float) -> float:
    """``1 / frame_time``, snapped to a whole number within 0.01% (``Frame Time:
    .0083333`` is 120 fps, rounded in the file, not 120.0005)."""
    fps = 1.0 / frame_time
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) <= 1e-4 * fps else fps


def _layout(skeleton: Skeleton) -> Iterator[tuple[int, list[int], list[int], list[int], str]]:
    """Per joint: its index, the columns of its position channels with their
    axes, and the columns of its rotation channels with their axis letters."""
    col = 0
    for j, chans in enumerate(skeleton.channels):
        pos_cols, pos_axes, rot_cols, rot_axes = [], [], [], ""
        for c in chans:
            if c.endswith("position"):
                pos_cols.append(col)
                pos_axes.append("XYZ".index(c[0]))
            else:
                rot_cols.append(col)
                rot_axes += c[0]
            col += 1
        yield j, pos_cols, pos_axes, rot_cols, rot_axes


def channels_to_local(skeleton: Skeleton, values: NDArray) -> tuple[NDArray, NDArray]:
    """Local translations (3, J, T) and rotations (4, J, T), component-major, from channel values (T, C)."""
    t = values.shape[0]
    columns = np.ascontiguousarray(values.T)  # (C, T): one row per channel
    translations = np.empty((3, skeleton.n_joints, t))
    translations[:] = skeleton.offsets.T[:, :, None]
    rotations = np.empty((4, skeleton.n_joints, t))
    rotations[:] = IDENTITY_QUAT[:, None, None]
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, pos_cols, pos_axes, rot_cols, rot_axes in _layout(skeleton):
        if pos_cols:
            translations[pos_axes, j] = columns[pos_cols]
        if rot_axes:
            joints, cols = by_order.setdefault(rot_axes, ([], []))
            joints.append(j)
            cols.append(rot_cols)
    for axes, (joints, cols) in by_order.items():
        angles = columns[np.array(cols).T]  # (len(axes), n, T)
        rotations[:, joints] = euler_components(list(angles), axes)
    return translations, rotations


def local_to_channels(skeleton: Skeleton, translations: NDArray, rotations: NDArray) -> NDArray:
    """Channel values (T, C) that reproduce local translations and rotations."""
    t = translations.shape[0]
    width = sum(len(c) for c in skeleton.channels)
    values = np.zeros((t, width))
    for j, pos_cols, pos_axes, rot_cols, rot_axes in _layout(skeleton):
        if pos_cols:
            values[:, pos_cols] = translations[:, j, pos_axes]
        if rot_axes:
            # complete a partial order (say "Z") to three axes and keep its leading angles
            full = rot_axes + "".join(a for a in "XYZ" if a not in rot_axes) if len(rot_axes) < 3 else rot_axes
            values[:, rot_cols] = quat_to_euler(rotations[:, j], full)[:, : len(rot_axes)]
    return values


def bvh_hierarchy(skeleton: Skeleton) -> str:
    """The ``HIERARCHY`` section of ``skeleton``: joints depth first (children in index order,
    an explicit stack), each with its ``OFFSET`` and, unless an end site, its ``CHANNELS``."""
    children: list[list[int]] = [[] for _ in skeleton.names]
    for j, p in enumerate(skeleton.parents[1:], 1):
        children[int(p)].append(j)
    out = ["HIERARCHY\n"]
    stack: list[tuple[int, int, bool]] = [(0, 0, False)]  # (joint, depth, closing its block)
    while stack:
        j, depth, closing = stack.pop()
        pad = "\t" * depth
        if closing:
            out.append(f"{pad}}}\n")
            continue
        if skeleton.parents[j] < 0:
            out.append(f"ROOT {skeleton.names[j]}\n")
        elif skeleton.end_site[j]:
            out.append(f"{pad}End Site\n")
        else:
            out.append(f"{pad}JOINT {skeleton.names[j]}\n")
        out.append(f"{pad}{{\n")
        out.append(f"{pad}\tOFFSET " + " ".join(f"{v:.6f}" for v in skeleton.offsets[j]) + "\n")
        if not skeleton.end_site[j]:
            chans = skeleton.channels[j]
            out.append(f"{pad}\tCHANNELS {len(chans)}" + "".join(f" {c}" for c in chans) + "\n")
        stack.append((j, depth, True))
        stack += [(c, depth + 1, False) for c in reversed(children[j])]
    return "".join(out)


def file_columns(skeleton: Skeleton) -> NDArray:
    """Where the file's channel columns come from: channel values laid out joint by joint in index
    order, ``values[:, file_columns(skeleton)]`` are in the order :func:`bvh_hierarchy` writes the
    joints (depth first). The identity for a skeleton whose index order is already depth first."""
    children: list[list[int]] = [[] for _ in skeleton.names]
    for j, p in enumerate(skeleton.parents[1:], 1):
        children[int(p)].append(j)
    counts = np.array([len(c) for c in skeleton.channels], dtype=np.intp)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack += reversed(children[j])
    return np.concatenate([np.arange(start[j], start[j] + counts[j]) for j in order] + [np.zeros(0, dtype=np.intp)])


def write_bvh(path_or_file, motion: Motion, frames: NDArray | None = None) -> None:
    """Write ``motion`` (or only the given frame indices) as BVH with its hierarchy."""
    skeleton = motion.skeleton
    index = np.arange(motion.n_frames) if frames is None else np.asarray(frames, dtype=np.intp)
    out = io.StringIO()
    out.write(bvh_hierarchy(skeleton))
    values = local_to_channels(skeleton, motion.translations[index], motion.rotations[index])[:, file_columns(skeleton)]
    out.write(f"MOTION\nFrames: {len(index)}\nFrame Time: {1.0 / motion.fps:.8f}\n")
    if values.shape[1]:
        np.savetxt(out, values, fmt="%.6f")
    text = out.getvalue()
    if hasattr(path_or_file, "write"):
        path_or_file.write(text)
    else:
        Path(path_or_file).write_text(text)
