"""A bounded reader of binary datagrams (NatNet, Xsens MVN, Axis Neuron): every read checks that the
bytes are there, every count that it fits what is left, and a failure is one
:class:`~replay.wire.messages.ProtocolError` line naming the protocol, the field and the offset."""

from __future__ import annotations

import struct

import numpy as np
from numpy.typing import NDArray

from replay.wire.messages import ProtocolError

__all__ = ["Reader", "widen"]

_STRUCTS: dict[str, struct.Struct] = {}


def _struct(fmt: str) -> struct.Struct:
    """One compiled struct per format (making one costs more than the read)."""
    s = _STRUCTS.get(fmt)
    if s is None:
        s = _STRUCTS[fmt] = struct.Struct(fmt)
    return s


class Reader:
    """Reads ``data`` front to back in byte order ``order`` (``"<"`` little-endian, ``">"`` big);
    ``what`` starts every error line (``"NatNet frame"``)."""

    def __init__(self, data: bytes | memoryview, what: str, order: str = "<", at: int = 0) -> None:
        self.data = memoryview(data)
        self.size = len(self.data)
        self.what, self.order, self.at = what, order, at

    @property
    def left(self) -> int:
        return self.size - self.at

    def fail(self, field: str, why: str) -> ProtocolError:
        return ProtocolError(f"{self.what}: {field} at byte {self.at}: {why}")

    def _take(self, n: int, field: str) -> memoryview:
        at = self.at
        if n < 0 or at + n > self.size:
            raise self.fail(field, f"needs {n} bytes, {self.size - at} left")
        self.at = at + n
        return self.data[at : at + n]

    def unpack(self, fmt: str, field: str) -> tuple:
        s = _struct(self.order + fmt)
        at = self.at
        if at + s.size > self.size:
            raise self.fail(field, f"needs {s.size} bytes, {self.size - at} left")
        self.at = at + s.size
        return s.unpack_from(self.data, at)

    def u8(self, field: str) -> int:
        return self.unpack("B", field)[0]

    def i16(self, field: str) -> int:
        return self.unpack("h", field)[0]

    def u16(self, field: str) -> int:
        return self.unpack("H", field)[0]

    def i32(self, field: str) -> int:
        return self.unpack("i", field)[0]

    def u32(self, field: str) -> int:
        return self.unpack("I", field)[0]

    def f32(self, field: str) -> float:
        return self.unpack("f", field)[0]

    def f64(self, field: str) -> float:
        return self.unpack("d", field)[0]

    def count(self, field: str, each: int, signed: bool = True) -> int:
        """A 32-bit count of items of at least ``each`` bytes: one that cannot fit what is left fails."""
        n = self.i32(field) if signed else self.u32(field)
        if n < 0 or n * max(each, 1) > self.left:
            raise self.fail(field, f"{n} items of {each} bytes do not fit the {self.left} bytes left")
        return n

    def skip(self, n: int, field: str) -> None:
        self._take(n, field)

    def raw(self, n: int, field: str) -> bytes:
        return bytes(self._take(n, field))

    def cstr(self, field: str, longest: int = 256) -> str:
        """A NUL-terminated UTF-8 string of at most ``longest`` bytes."""
        end = bytes(self.data[self.at : self.at + longest + 1]).find(b"\0")
        if end < 0:
            raise self.fail(field, f"no NUL within {longest + 1} bytes")
        text = self._take(end + 1, field)[:end]
        try:
            return bytes(text).decode("utf-8")
        except UnicodeDecodeError:
            raise self.fail(field, "not UTF-8") from None

    def fixed_str(self, n: int, field: str) -> str:
        """A string in a field of ``n`` bytes, ending at its first NUL."""
        text = bytes(self._take(n, field)).split(b"\0", 1)[0]
        return text.decode("utf-8", errors="replace")

    def array(self, dtype: np.dtype, n: int, field: str) -> NDArray:
        """``n`` records of ``dtype`` (in this reader's byte order), copied out."""
        dt = np.dtype(dtype).newbyteorder(">" if self.order == ">" else "<")
        return np.frombuffer(self._take(dt.itemsize * n, field), dtype=dt).copy()

    def floats(self, n: int, field: str) -> NDArray:
        """``n`` float32 values as float64, each finite."""
        values = widen(self.array(np.dtype("f4"), n, field))
        if not np.isfinite(values).all():
            raise self.fail(field, "values must be finite")
        return values

    def end(self, field: str = "the end") -> None:
        if self.left:
            raise self.fail(field, f"{self.left} bytes left over")


def widen(values: NDArray) -> NDArray:
    """float32 values as float64. A signalling NaN (any bytes can spell one) becomes a quiet NaN
    without the floating-point warning its conversion raises: the caller's finiteness check, which
    every decoder makes next, is what refuses it."""
    with np.errstate(invalid="ignore"):
        return values.astype(np.float64)
