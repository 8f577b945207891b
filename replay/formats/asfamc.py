"""Acclaim ASF (skeleton) and AMC (motion), as written by Vicon for CMU and HDM05.

Conventions, from the Acclaim format and the CMU parsers:

- A bone rotates about its start, the end of its parent bone. Each bone
  becomes a joint at its start, so joints match BVH conversions of the same
  data (``lfemur`` is the hip, like BVH's ``LeftUpLeg``); each leaf bone also
  gets an end site at its tip, named ``<bone>_end``.
- ``direction`` and ``length`` are in the global rest frame; ``axis ax ay az
  XYZ`` gives the bone's frame C, rotations applied in the order of the
  letters (X first: ``C = Rz Ry Rx``). A bone's ``dof`` values are applied in
  the order listed, likewise. The joint's local rotation is ``C M C^-1``.
- The root's ``order`` lists its AMC values (``TX TY TZ RX RY RZ``); its
  frame comes from ``orientation`` with the root ``axis`` order.
- ``:units length L`` means lengths are inches / L (CMU: 0.45); ``angle
  deg|rad`` applies to ``axis`` and, unless the AMC says ``:RADIANS`` or
  ``:DEGREES``, to the motion.
- Comment lines (``#``) may appear anywhere; files are read as Latin-1.
- AMC files carry no frame rate: 120 Hz (CMU, HDM05) unless told otherwise.

Every problem raises :class:`~replay.errors.MocapFormatError` with the line.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.formats.reading import ascii_float, ascii_int, motion_from_local, number_problem, read_text
from replay.kinematics import IDENTITY_QUAT, euler_to_quat, quat_conj, quat_mul
from replay.limits import MAX_JOINTS, check_size, within_bounds
from replay.skeleton import Motion, Skeleton

__all__ = ["AMC_DEFAULT_FPS", "Asf", "parse_asf", "read_amc", "read_asf"]

AMC_DEFAULT_FPS = 120.0

_ROT = {"rx": "X", "ry": "Y", "rz": "Z"}
_TRANS = {"tx": 0, "ty": 1, "tz": 2}
_BVH_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
_BVH_JOINT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")


@dataclass
class _Bone:
    name: str
    line: int
    direction: NDArray = field(default_factory=lambda: np.zeros(3))
    length: float = 0.0
    axis: NDArray = field(default_factory=lambda: np.zeros(3))
    axis_order: str = "XYZ"
    dof: tuple[str, ...] = ()


@dataclass(frozen=True)
class Asf:
    """A parsed ASF: the joint skeleton plus what reading an AMC needs.

    ``dof[name]`` lists a bone's AMC values in file order (``("rx", "rz")``);
    the root's is its ``order`` in lower case.
    """

    skeleton: Skeleton
    path: str
    length_unit: float
    degrees: bool
    dof: dict[str, tuple[str, ...]]
    joint_of: dict[str, int]
    frame_quat: dict[str, NDArray]  # bone frame C as a quaternion


def _read_lines(path: str | os.PathLike) -> list[str]:
    return read_text(path).splitlines()


#: ``:units length L`` (lengths are inches / L) from 1e-6 to 1e6
LENGTH_UNIT_RANGE = (1e-6, 1e6)


def _floats(words: list[str], n: int, path: str, line: int, what: str) -> NDArray:
    if len(words) < n:
        raise MocapFormatError(path, f"{what}: expected {n} numbers, found {len(words)}", line)
    values = [ascii_float(w) for w in words[:n]]
    if None in values:
        bad = words[values.index(None)]
        raise MocapFormatError(path, f"{what}: {number_problem(bad)}", line)
    return np.array(values)


def _axis_order(words: list[str], k: int, path: str, line: int, what: str) -> str:
    """The rotation order at ``words[k]`` (XYZ when absent): a permutation of XYZ."""
    order = words[k].upper() if len(words) > k else "XYZ"
    if sorted(order) != ["X", "Y", "Z"]:
        raise MocapFormatError(path, f"{what}: axis order {words[k]!r} is not a permutation of XYZ", line)
    return order


def _extrinsic_quat(angles_deg: NDArray, order: str) -> NDArray:
    """Rotations applied in the order of ``order`` (first letter first), (..., n) -> (..., 4)."""
    return euler_to_quat(angles_deg[..., ::-1], order[::-1])


def read_asf(path: str | os.PathLike) -> Asf:
    """Read an ASF skeleton."""
    return parse_asf(_read_lines(path), str(path))


def parse_asf(lines: list[str], path: str = "<string>") -> Asf:
    """Parse the lines of an ASF file."""
    sections = _AsfSections(path)
    for number, raw in enumerate(lines, 1):
        sections.line(raw.split(), number)
    return _skeleton(sections, path, max(len(lines), 1))


class _AsfSections:
    """What the sections of an ASF say, read line by line (``:units``, ``:root``, ``:bonedata``,
    ``:hierarchy``; others are skipped)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.section = ""
        self.length_unit = 1.0
        self.degrees = True
        self.root_order: tuple[str, ...] = ()
        self.root_axis = "XYZ"
        self.root_position = np.zeros(3)
        self.root_orientation = np.zeros(3)
        self.bones: dict[str, _Bone] = {}
        self.bone: _Bone | None = None  # the block being read
        self.children: dict[str, list[str]] = {"root": []}
        self.seen_hierarchy = False

    def line(self, words: list[str], number: int) -> None:
        if not words or words[0].startswith("#"):
            return
        key = words[0].lower()
        if key.startswith(":"):
            self.section = key
            self.seen_hierarchy |= key == ":hierarchy"
        elif self.section == ":units":
            self._units(key, words, number)
        elif self.section == ":root":
            self._root(key, words, number)
        elif self.section == ":bonedata":
            self._bonedata(key, words, number)
        elif self.section == ":hierarchy":
            self._hierarchy(key, words, number)

    def _units(self, key: str, words: list[str], number: int) -> None:
        path = self.path
        if key == "length":
            self.length_unit = float(_floats(words[1:], 1, path, number, "length")[0])
            low, high = LENGTH_UNIT_RANGE
            if not low <= self.length_unit <= high:
                raise MocapFormatError(path, f"length unit {words[1]} is outside {low:g} to {high:g}", number)
        elif key == "angle":
            unit = words[1].lower() if len(words) > 1 else ""
            if unit not in ("deg", "degree", "degrees", "rad", "radian", "radians"):
                raise MocapFormatError(path, f"angle unit {' '.join(words[1:])!r}: expected deg or rad", number)
            self.degrees = unit.startswith("deg")

    def _root(self, key: str, words: list[str], number: int) -> None:
        path = self.path
        if key == "order":
            self.root_order = _dof(words, path, number, "root order")
        elif key == "axis":
            self.root_axis = _axis_order(words, 1, path, number, "root axis")
        elif key == "position":
            self.root_position = _floats(words[1:], 3, path, number, "root position")
        elif key == "orientation":
            self.root_orientation = _floats(words[1:], 3, path, number, "root orientation")

    def _bonedata(self, key: str, words: list[str], number: int) -> None:
        path, bone = self.path, self.bone
        if key == "begin":
            self.bone = _Bone(name="", line=number)
        elif key == "end":
            if bone is None or not bone.name:
                raise MocapFormatError(path, "bone without a name", number)
            if bone.name in self.bones or bone.name == "root":
                raise MocapFormatError(path, f"bone {bone.name!r} defined twice", number)
            self.bones[bone.name] = bone
            self.bone = None
        elif bone is None:
            raise MocapFormatError(path, f"{words[0]!r} outside a begin/end block", number)
        elif key == "name":
            bone.name = words[1] if len(words) > 1 else ""
        elif key == "direction":
            bone.direction = _floats(words[1:], 3, path, number, "direction")
        elif key == "length":
            bone.length = float(_floats(words[1:], 1, path, number, "length")[0])
            if bone.length < 0:
                raise MocapFormatError(path, f"bone {bone.name!r}: negative length {words[1]}", number)
        elif key == "axis":
            bone.axis = _floats(words[1:], 3, path, number, "axis")
            bone.axis_order = _axis_order(words, 4, path, number, f"bone {bone.name!r}")
        elif key == "dof":
            bone.dof = _dof(words, path, number, f"bone {bone.name!r}: dof")
        # id, limits and their continuation lines, bodymass, cofmass: not needed

    def _hierarchy(self, key: str, words: list[str], number: int) -> None:
        if key in ("begin", "end"):
            return
        parent = words[0]
        if parent != "root" and parent not in self.bones:
            raise MocapFormatError(self.path, f"hierarchy names unknown bone {parent!r}", number)
        for child in words[1:]:
            if child not in self.bones:
                raise MocapFormatError(self.path, f"hierarchy names unknown bone {child!r}", number)
            self.children.setdefault(parent, []).append(child)


def _skeleton(s: _AsfSections, path: str, last: int) -> Asf:
    """The joint tree of the sections read: a joint per bone at its parent's tip (depth first in
    file order), an end site at the tip of each bone without children."""
    bones = s.bones
    if s.bone is not None:
        raise MocapFormatError(path, "bone block not closed with 'end'", last)
    if not s.seen_hierarchy:
        raise MocapFormatError(path, "no :hierarchy section" if bones or s.root_order else "empty file", last)
    if not s.root_order:
        raise MocapFormatError(path, "no root order in :root", last)
    scale = 1.0 if s.degrees else np.rad2deg(1.0)

    names: list[str] = ["root"]
    parents: list[int] = [-1]
    offsets: list[NDArray] = [s.root_position]
    channels: list[tuple[str, ...]] = [_BVH_ROOT_CHANNELS]
    end_site: list[bool] = [False]
    joint_of = {"root": 0}
    frame_quat = {"root": _extrinsic_quat(s.root_orientation * scale, s.root_axis)}
    dof = {"root": s.root_order}
    placed: set[str] = {"root"}

    # depth first in file order, with an explicit stack (a long chain must not exhaust Python's stack)
    stack: list[tuple[str, int, NDArray]] = [(child, 0, np.zeros(3)) for child in reversed(s.children["root"])]
    while stack:
        name, parent_joint, offset = stack.pop()
        if name in placed:
            raise MocapFormatError(path, f"bone {name!r} has two parents in :hierarchy", bones[name].line)
        placed.add(name)
        b = bones[name]
        joint_of[name] = len(names)
        names.append(name)
        parents.append(parent_joint)
        offsets.append(offset)
        channels.append(_BVH_JOINT_CHANNELS)
        end_site.append(False)
        frame_quat[name] = _extrinsic_quat(b.axis * scale, b.axis_order)
        dof[name] = b.dof
        tip = b.direction * b.length
        kids = s.children.get(name, [])
        if not kids:
            names.append(f"{name}_end")
            parents.append(joint_of[name])
            offsets.append(tip)
            channels.append(())
            end_site.append(True)
        stack.extend((child, joint_of[name], tip) for child in reversed(kids))

    if len(names) > MAX_JOINTS:
        raise MocapFormatError(path, f"{len(bones)} bones make {len(names)} joints, more than {MAX_JOINTS}", last)
    loose = [n for n in bones if n not in placed]
    if loose:
        raise MocapFormatError(path, f"bone {loose[0]!r} is not in the :hierarchy", bones[loose[0]].line)
    skeleton = Skeleton(tuple(names), np.array(parents), np.array(offsets), tuple(channels), np.array(end_site))
    return Asf(skeleton, path, s.length_unit, s.degrees, dof, joint_of, frame_quat)


def _dof(words: list[str], path: str, line: int, what: str) -> tuple[str, ...]:
    """Degrees of freedom (``rx``, ``tz``, ...) after the keyword, each at most once."""
    dof = tuple(w.lower() for w in words[1:])
    bad = [d for d in dof if d not in _ROT and d not in _TRANS]
    if bad:
        raise MocapFormatError(path, f"{what}: unsupported value {bad[0]!r}", line)
    if len(set(dof)) != len(dof):
        raise MocapFormatError(path, f"{what}: a value appears twice", line)
    return dof


def read_amc(path: str | os.PathLike, asf: Asf | str | os.PathLike, fps: float | None = None) -> Motion:
    """Read an AMC trial on its ASF skeleton (an :class:`Asf` or a path)."""
    if not isinstance(asf, Asf):
        asf = read_asf(asf)
    path = str(path)
    lines = _read_lines(path)
    degrees = asf.degrees
    first = None
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            if s.upper().startswith(":RADIANS"):
                degrees = False
            elif s.upper().startswith(":DEGREES"):
                degrees = True
            continue
        first = i
        break
    if first is None:
        raise MocapFormatError(path, "no frames" if lines else "empty file", max(len(lines), 1))
    fast = _amc_frames_regular(lines, first, asf, path)
    values, frames = fast if fast is not None else _amc_frames(lines, first, asf, path)
    if not degrees:
        for name in values:
            rot = [k for k, d in enumerate(asf.dof[name]) if d in _ROT]
            values[name][:, rot] = np.rad2deg(values[name][:, rot])
    return _motion(asf, values, frames, fps or AMC_DEFAULT_FPS, path)


def _amc_frames_regular(lines: list[str], first: int, asf: Asf, path: str) -> tuple[dict[str, NDArray], int] | None:
    """The fast path: every frame lists the same bones in the same order, as
    Vicon writes them. Tokens are split once and converted as one array.
    Returns None when the file is not that regular (or not valid), and the
    line-by-line reader then parses it and names any bad line."""
    body = lines[first:]
    while body and not body[-1].strip():
        body = body[:-1]
    if not body or ascii_int(body[0].strip()) is None:
        return None
    try:
        per_frame = next(i for i, line in enumerate(body[1:], 1) if ascii_int(line.strip()) is not None)
    except StopIteration:
        per_frame = len(body)
    if len(body) % per_frame:
        return None
    count = len(body) // per_frame
    check_size(path, count, asf.skeleton.n_joints, sum(map(len, body)), first + 1)
    bones = [line.split(None, 1)[0] if line.strip() else "" for line in body[1:per_frame]]
    if sorted(bones) != sorted(n for n, d in asf.dof.items() if d):
        return None
    widths = [1] + [1 + len(asf.dof[b]) for b in bones]
    tokens = " ".join(body).split()
    if len(tokens) != count * sum(widths):
        return None
    table = np.array(tokens, dtype=object).reshape(count, sum(widths))
    starts = np.cumsum([0] + widths[:-1])
    if not (table[:, starts[1:]] == np.array(bones, dtype=object)).all():
        return None
    heads = table[:, 0]
    # frame numbers as ASCII digits that fit (at most 18: ascii_int's bound) before any conversion;
    # anything else is the line-by-line reader's to name
    if not all(isinstance(h, str) and len(h) <= 18 and h.isascii() and h.isdigit() for h in heads):
        return None
    numbers = heads.astype(np.int64)
    if not (numbers == numbers[0] + np.arange(count)).all():
        return None
    values = {}
    columns = [table[:, start + 1 : start + width] for start, width in zip(starts[1:], widths[1:])]
    text = "".join("".join(c.ravel()) for c in columns)
    if not text.isascii() or "_" in text:  # Python's float takes other scripts' digits and 1_000
        return None
    try:
        for b, c in zip(bones, columns):
            values[b] = c.astype(np.float64)
    except ValueError:
        return None
    if not all(within_bounds(v).all() for v in values.values()):
        return None
    return values, count


def _amc_frames(lines: list[str], first: int, asf: Asf, path: str) -> tuple[dict[str, NDArray], int]:
    """Per bone, the AMC values of every frame, (T, len(dof))."""
    rows: dict[str, list[list[float | None]]] = {name: [] for name, d in asf.dof.items() if d}
    n_bytes = sum(map(len, lines[first:]))
    expected_frame = None
    frame_line = 0
    count = 0
    in_frame: set[str] = set()

    def close_frame() -> None:
        missing = [n for n in rows if n not in in_frame]
        if missing:
            raise MocapFormatError(
                path, f"frame {(expected_frame or 1) - 1} has no values for bone {missing[0]!r}", frame_line
            )

    for number in range(first + 1, len(lines) + 1):
        words = lines[number - 1].split()
        if not words or words[0].startswith("#"):
            continue
        head = words[0]
        frame = ascii_int(head) if len(words) == 1 else None
        if frame is None and len(words) == 1 and head.isascii() and head.isdigit() and head not in asf.dof:
            raise MocapFormatError(path, f"frame number {head[:24]!r} is out of range (at most 18 digits)", number)
        if frame is not None:
            if expected_frame is not None:
                close_frame()
                if frame != expected_frame:
                    raise MocapFormatError(path, f"frame {frame} follows frame {expected_frame - 1}", number)
            expected_frame = frame + 1
            frame_line = number
            count += 1
            check_size(path, count, asf.skeleton.n_joints, n_bytes, number)
            in_frame = set()
            continue
        if expected_frame is None:
            raise MocapFormatError(path, f"expected a frame number, found {head!r}", number)
        if head not in asf.dof:
            raise MocapFormatError(path, f"bone {head!r} is not in the skeleton {asf.path}", number)
        n = len(asf.dof[head])
        if len(words) - 1 != n:
            raise MocapFormatError(path, f"bone {head!r} needs {n} values, found {len(words) - 1}", number)
        if head in in_frame:
            raise MocapFormatError(path, f"bone {head!r} appears twice in frame {expected_frame - 1}", number)
        in_frame.add(head)
        row = [ascii_float(w) for w in words[1:]]
        if None in row:
            bad = words[1 + row.index(None)]
            raise MocapFormatError(path, f"bone {head!r}: {number_problem(bad)}", number)
        if head in rows:  # a bone without dof may be listed, with no values
            rows[head].append(row)
    if expected_frame is None:
        raise MocapFormatError(path, "no frames", max(len(lines), 1))
    close_frame()
    values = {name: np.array(r, dtype=np.float64).reshape(count, -1) for name, r in rows.items()}
    return values, count


def _motion(asf: Asf, values: dict[str, NDArray], frames: int, fps: float, path: str) -> Motion:
    skeleton = asf.skeleton
    translations = np.empty((3, skeleton.n_joints, frames))  # component-major, as the FK core wants
    translations[:] = skeleton.offsets.T[:, :, None]
    rotations = np.empty((4, skeleton.n_joints, frames))
    rotations[:] = IDENTITY_QUAT[:, None, None]
    for name, v in values.items():
        j = asf.joint_of[name]
        dof = asf.dof[name]
        rot = [k for k, d in enumerate(dof) if d in _ROT]
        for k, d in enumerate(dof):
            if d in _TRANS:
                if name == "root":
                    translations[_TRANS[d], j] = v[:, k]
                else:
                    translations[_TRANS[d], j] += v[:, k]
        if rot:
            c = asf.frame_quat[name]
            m = _extrinsic_quat(v[:, rot], "".join(_ROT[dof[k]] for k in rot))
            rotations[:, j] = quat_mul(quat_mul(c, m), quat_conj(c)).T  # C M C^-1
    unit = {0.45: "cmu", 1.0: "in"}.get(round(asf.length_unit, 9), f"in/{asf.length_unit:g}")
    return motion_from_local(skeleton, translations, rotations, fps, path, unit, 0.0254 / asf.length_unit)
