"""Which monitor runs which partition: rendezvous (highest random weight) hashing, pure.

Every monitor computes the same answer from the same list of monitors alive, with no
coordinator: partition ``p`` goes to the monitor whose hash of ``(p, monitor)`` is highest. A
monitor that joins takes only the partitions it now wins (about ``P / M`` of them) and the others
keep theirs; one that leaves hands only its own to the rest. The leases
(:mod:`stream.cluster.source`) make sure no two run a partition at once while they agree.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

__all__ = ["owner", "wanted"]


def _weight(partition: int, monitor: str) -> int:
    digest = hashlib.blake2b(f"{partition}/{monitor}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def owner(partition: int, monitors: Iterable[str]) -> str | None:
    """The monitor that runs ``partition`` (ties, impossible in practice, go to the smaller name);
    None when there is none."""
    best = None
    for m in monitors:
        key = (_weight(partition, m), m)
        if best is None or key > best:
            best = key
    return None if best is None else best[1]


def wanted(me: str, monitors: Iterable[str], partitions: int) -> set[int]:
    """The partitions ``me`` should run, given the monitors alive (``me`` among them or not)."""
    alive = set(monitors) | {me}
    return {p for p in range(partitions) if owner(p, alive) == me}
