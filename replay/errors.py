"""The one error type every reader raises for a file it cannot use."""

from __future__ import annotations

__all__ = ["MocapFormatError"]


class MocapFormatError(ValueError):
    """A motion file is malformed.

    ``str(error)`` is one line: ``path:line: reason`` (``path: reason`` when no
    line applies), so the CLI can print it as it is.
    """

    def __init__(self, path: object, reason: str, line: int | None = None) -> None:
        self.path = str(path)
        self.line = line
        self.reason = " ".join(reason.split())  # always one line
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {self.reason}")
