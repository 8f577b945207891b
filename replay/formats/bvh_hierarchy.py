"""BVH's ``HIERARCHY`` section: its tokens with their lines, and the joints they declare (see
:mod:`replay.formats.bvh` for what the reader takes). Every problem raises
:class:`~replay.errors.MocapFormatError` with the line."""

from __future__ import annotations

import re

from replay.errors import MocapFormatError
from replay.formats.reading import ascii_float, ascii_int, number_problem
from replay.limits import MAX_JOINTS

__all__ = ["parse_hierarchy"]

_CHANNEL = re.compile(r"^([XYZ])(position|rotation)$", re.IGNORECASE)


def parse_hierarchy(lines: list[str], path: str) -> tuple[tuple[list, list, list, list, list], int | None]:
    """The joints a BVH file's ``lines`` declare, as (names, parents, offsets, channels, end_site)
    lists in file order, and the index of its ``MOTION`` line (None: it has none). ``path`` names
    the file in errors."""
    tok = _Tokens(lines, path)
    if not tok.items:
        raise MocapFormatError(path, "empty file, expected HIERARCHY", 1)
    return _parse_hierarchy(tok), tok.motion_line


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
