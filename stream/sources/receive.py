"""Reading what waits on a non-blocking socket, each message stamped with its arrival time."""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["take"]


def take(receive: Callable[[], object], empty: type[BaseException], limit: int) -> list:
    """Up to ``limit`` ``(message, arrival)`` pairs from a non-blocking ``receive`` that raises ``empty``
    when nothing more is waiting."""
    batch: list = []
    while len(batch) < limit:
        try:
            message = receive()
        except empty:
            break
        batch.append((message, time.perf_counter()))
    return batch
