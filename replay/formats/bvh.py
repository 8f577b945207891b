"""Biovision BVH: read a file into a :class:`~replay.skeleton.Motion`, write one back, or write one as
its frames come (:class:`BvhWriter`, what ``kfm monitor --record`` uses).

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

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.formats.bvh_hierarchy import parse_hierarchy
from replay.formats.reading import ascii_float, ascii_int, motion_from_local, number_problem, read_text
from replay.kinematics import IDENTITY_QUAT, euler_components, frame_blocks, quat_to_euler
from replay.limits import check_size, fps_problem, within_bounds
from replay.skeleton import Motion, Skeleton

__all__ = ["BvhWriter", "bvh_hierarchy", "file_columns", "parse_bvh", "read_bvh", "repair_bvh", "write_bvh"]


def read_bvh(path: str | os.PathLike, fps: float | None = None) -> Motion:
    """Read a BVH file. ``fps`` overrides the file's ``Frame Time``."""
    return parse_bvh(read_text(path), str(path), fps=fps)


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
    rows = len(data) - data.count("") - sum(map(str.isspace, data))  # the lines that are not blank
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
    (names, parents, offsets, channels, end_site), motion_line = parse_hierarchy(lines, path)
    if motion_line is None:
        raise MocapFormatError(path, "no MOTION section", len(lines))
    frames, dt, first, frames_line = _motion_header(lines, motion_line, path)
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
    """Local translations (3, J, T) and rotations (4, J, T), component-major, from channel values
    (T, C); the Euler angles a block of frames at a time (:func:`~replay.kinematics.frame_blocks`)."""
    t = values.shape[0]
    translations = np.empty((3, skeleton.n_joints, t))
    translations[:] = skeleton.offsets.T[:, :, None]
    rotations = np.empty((4, skeleton.n_joints, t))
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, pos_cols, pos_axes, rot_cols, rot_axes in _layout(skeleton):
        if pos_cols:
            translations[pos_axes, j] = values[:, pos_cols].T
        if rot_axes:
            joints, cols = by_order.setdefault(rot_axes, ([], []))
            joints.append(j)
            cols.append(rot_cols)
        else:
            rotations[:, j] = IDENTITY_QUAT[:, None]
    for axes, (joints, cols) in by_order.items():
        index = np.array(cols).T  # (len(axes), n): the column of each axis' angle of each joint
        for b in frame_blocks(t, len(joints)):  # a temporary is (n, frames)
            angles = values[b].T[index]  # (len(axes), n, frames of the block)
            rotations[:, joints, b] = euler_components(angles, axes)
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
    """Write ``motion`` (or only the given frame indices) as BVH with its hierarchy: the header and
    the rows as :class:`BvhWriter` writes them, with the count known at once."""
    skeleton = motion.skeleton
    index = np.arange(motion.n_frames) if frames is None else np.asarray(frames, dtype=np.intp)
    values = local_to_channels(skeleton, motion.translations[index], motion.rotations[index])[:, file_columns(skeleton)]
    rows = _rows(values) if values.shape[1] else []
    text = _header(skeleton, motion.fps, str(len(index))) + "".join(line + "\n" for line in rows)
    if hasattr(path_or_file, "write"):
        path_or_file.write(text)
    else:
        Path(path_or_file).write_text(text)


def _header(skeleton: Skeleton, fps: float, count: str) -> str:
    """The hierarchy and the MOTION section's two lines, with ``count`` as the frame count's field."""
    return bvh_hierarchy(skeleton) + f"MOTION\n{_COUNT}{count}\nFrame Time: {1.0 / fps:.9f}\n"


def _rows(values: NDArray) -> list[str]:
    """Rows of channel values (n, C) in file order as BVH data lines (no newline), 6 decimals."""
    rows = values.reshape(len(values), -1)
    line = " ".join(["%.6f"] * rows.shape[1])  # a row formatted at once: half the time of a value at a time
    return [line % tuple(row) for row in rows.tolist()]


_COUNT = "Frames: "
_WIDTH = 12  # digits a streamed file's count has room for, updated in place


class BvhWriter:
    """A BVH file written as its frames come: the hierarchy of ``skeleton`` and a ``Frames:`` count
    first, then, at each :meth:`flush`, the rows added since in one ``write`` of whole lines, and the
    count updated in place after them. A file cut off between the two (SIGKILL) has a count behind
    its lines, which :func:`repair_bvh` fixes. The file must not exist yet."""

    def __init__(self, path: str | os.PathLike, skeleton: Skeleton, fps: float) -> None:
        header = _header(skeleton, fps, f"{0:<{_WIDTH}d}")
        columns = file_columns(skeleton)
        # the hierarchy is written depth first: a skeleton listed otherwise has its columns reordered
        self.columns = None if np.array_equal(columns, np.arange(len(columns))) else columns
        self.count_at = header.index(_COUNT) + len(_COUNT)
        self.frames = 0  # rows written
        self.lines: list[str] = []  # rows added, not yet written
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        os.write(self.fd, header.encode())

    def add(self, values: NDArray) -> None:
        """Rows of channel values (n, C), the joints in the skeleton's index order."""
        rows = values.reshape(len(values), -1)
        self.lines += _rows(rows if self.columns is None else rows[:, self.columns])

    def flush(self) -> None:
        """Write the rows added, then their count."""
        if self.lines:
            os.write(self.fd, ("\n".join(self.lines) + "\n").encode())  # whole lines, in one write
            self.frames += len(self.lines)
            self.lines = []
            os.pwrite(self.fd, f"{self.frames:<{_WIDTH}d}".encode(), self.count_at)

    def close(self) -> None:
        self.flush()
        os.close(self.fd)


def repair_bvh(path: str | os.PathLike) -> tuple[int, int]:
    """Make a BVH file's ``Frames:`` count its whole data lines (a partial last line is cut), as a
    :class:`BvhWriter` cut off leaves it. Returns (the count it had, the count it has)."""
    data = Path(path).read_bytes()
    at = data.find(b"\nMOTION")
    count = data.find(_COUNT.encode(), at)
    if at < 0 or count < 0:
        raise ValueError(f"{path}: not a BVH file (no MOTION section)")
    start = data.index(b"\n", data.index(b"Frame Time", count)) + 1
    body = data[start:]
    whole = body[: body.rfind(b"\n") + 1] if body.endswith(b"\n") is False else body
    lines = whole.count(b"\n")
    field_at = count + len(_COUNT)
    field_end = data.index(b"\n", field_at)
    old = int(data[field_at:field_end].split()[0] or b"0")
    with open(path, "r+b") as f:
        f.seek(field_at)
        f.write(f"{lines:<{field_end - field_at}d}".encode())
        f.truncate(start + len(whole))
    return old, lines
