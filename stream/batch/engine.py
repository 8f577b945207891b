"""Run a task over a library: in this process (``jobs=1``), on a local dask cluster of processes,
or on an existing dask cluster (``scheduler``); long clips first; results stored as each clip
finishes; clips whose result is stored already are reused; every clip ends up exactly once.

The engine is ``dask.distributed`` for both the local cluster and a remote one: the client
submits one task per clip (:mod:`stream.batch.tasks`, the clip's path and the settings), with
the clip's frame count as its priority, so the scheduler starts the longest first. A worker
that dies has its tasks run again on another (dask's own rescheduling); a task that kills
three workers in turn is reported as that clip's failure. The client writes each result, so
a clip is written once however often it was run. Workers read clips by path: on a cluster, the
same path must name the same file on every machine (a shared filesystem).
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stream.batch.library import Clip, content_hash
from stream.batch.progress import ProgressBar
from stream.batch.store import ResultStore
from stream.batch.tasks import TASKS

__all__ = ["BatchRun", "ClipOutcome", "default_jobs", "run_batch"]

#: How long the client waits for a scheduler to answer and for a first worker.
CONNECT_TIMEOUT = 30.0


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@dataclass
class ClipOutcome:
    """One clip's end: its result document, or the one line that says why there is none;
    ``reused`` when the result came from an earlier run's output."""

    clip: Clip
    result: dict[str, Any] | None = None
    error: str | None = None
    reused: bool = False


@dataclass
class BatchRun:
    """A finished run: every clip's outcome in the order the clips were named, and where it ran."""

    kind: str
    settings: dict[str, Any]
    outcomes: list[ClipOutcome]
    seconds: float
    engine: str  # "this process", "local cluster of N processes", or the scheduler's address
    workers: int = 1
    counts: dict[str, int] = field(default_factory=dict)
    store: ResultStore | None = None  # the --out folder the results went to

    @property
    def failed(self) -> list[ClipOutcome]:
        return [o for o in self.outcomes if o.error is not None]


def run_batch(
    kind: str,
    clips: Sequence[Clip],
    settings: dict[str, Any],
    *,
    out: Path | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
    force: bool = False,
    on_outcome: Callable[[ClipOutcome], None] | None = None,
    progress: ProgressBar | None = None,
) -> BatchRun:
    """Run ``TASKS[kind]`` on every clip. ValueError, one line, for an output folder that cannot
    be written or a scheduler that cannot be reached."""
    t0 = time.monotonic()
    store = ResultStore(out, kind, settings) if out is not None else None
    outcomes: dict[str, ClipOutcome] = {}
    contents: dict[str, str] = {}
    todo: list[Clip] = []

    def finish(outcome: ClipOutcome) -> None:
        outcomes[outcome.clip.name] = outcome
        if store is not None and outcome.result is not None and not outcome.reused:
            try:
                store.write(outcome.clip, contents[outcome.clip.name], outcome.result)
            except OSError as e:  # a full disk, a folder made read-only: the run cannot keep its results
                raise ValueError(f"--out {out}: cannot write {store.path(outcome.clip)} ({e.strerror or e})") from None
        if progress is not None:
            progress.clear()
        if on_outcome is not None:
            on_outcome(outcome)
        if progress is not None:
            progress.advance(skipped=outcome.reused)

    for clip in clips:
        try:
            contents[clip.name] = content_hash(clip.path)
        except OSError as e:
            finish(ClipOutcome(clip, error=f"{clip.path}: {_no_file(e)}"))
            continue
        stored = store.done(clip, contents[clip.name]) if store is not None and not force else None
        if stored is not None:
            finish(ClipOutcome(clip, result=stored, reused=True))
        else:
            todo.append(clip)
    todo.sort(key=lambda c: -c.frames)  # long clips first (sort is stable: ties keep their order)
    task = TASKS[kind]
    if scheduler is None and min(jobs, len(todo)) <= 1:
        engine, workers = "this process", 1
        for clip in todo:
            finish(_outcome(clip, task(os.fspath(clip.path), settings)))
    else:
        engine, workers = _run_on_dask(task, todo, settings, jobs, scheduler, finish)
    ordered = [outcomes[c.name] for c in clips]
    return BatchRun(kind, settings, ordered, time.monotonic() - t0, engine, workers, _counts(ordered), store)


def _counts(outcomes: list[ClipOutcome]) -> dict[str, int]:
    """The clips, and those computed, reused and failed."""
    return {
        "clips": len(outcomes),
        "computed": sum(1 for o in outcomes if not o.reused and o.error is None),
        "reused": sum(1 for o in outcomes if o.reused),
        "failed": sum(1 for o in outcomes if o.error is not None),
    }


def _reachable(scheduler: str) -> None:
    """ValueError, one line, when nothing listens at a ``tcp://HOST:PORT`` scheduler address (dask's
    client would retry for ``CONNECT_TIMEOUT``); other addresses are left to dask."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    if parts.scheme != "tcp" or parts.hostname is None or parts.port is None:
        return
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=5.0):
            pass
    except OSError as e:
        raise ValueError(f"--scheduler {scheduler}: cannot connect ({e.strerror or e})") from None


def _no_file(e: OSError) -> str:
    return "no such file" if isinstance(e, FileNotFoundError) else f"cannot read ({e.strerror or e})"


def _outcome(clip: Clip, doc: dict[str, Any]) -> ClipOutcome:
    if "error" in doc:
        return ClipOutcome(clip, error=str(doc["error"]))
    return ClipOutcome(clip, result=doc["result"])


def _local_cluster(jobs: int):
    """A local dask cluster of ``jobs`` one-thread worker processes on 127.0.0.1, no dashboard."""
    import dask
    from distributed import LocalCluster

    # dask's nanny sets MALLOC_TRIM_THRESHOLD_ in its workers, which turns off glibc's adaptive
    # mmap threshold: every large temporary array is then mapped and unmapped, and the shared
    # set's evaluation took 56 s on two workers instead of 43 s. The one-thread BLAS settings stay.
    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ"))
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        return LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )


def _connect(scheduler: str):
    """A client of the cluster at ``scheduler``; ValueError saying why when there is none there."""
    from distributed import Client

    _reachable(scheduler)
    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler {scheduler}: cannot connect ({e})") from None


def _submit_all(client, task, todo: list[Clip], settings, finish) -> None:
    """Every clip as one task, the longest first; each outcome to ``finish`` as it completes."""
    from distributed import as_completed

    run = uuid.uuid4().hex[:8]
    futures = {
        client.submit(
            task, os.fspath(clip.path), settings, key=f"kfm-{clip.name}-{run}", priority=clip.frames, pure=False
        ): clip
        for clip in todo
    }
    for future in as_completed(futures):
        clip = futures[future]
        if future.status == "error":
            error = future.exception()
            finish(ClipOutcome(clip, error=f"{clip.path}: {type(error).__name__}: {error}"))
        else:
            finish(_outcome(clip, future.result()))
        future.release()


def _run_on_dask(task, todo: list[Clip], settings, jobs: int, scheduler: str | None, finish) -> tuple[str, int]:
    """Submit every clip to a dask cluster (a local one of ``jobs`` processes, or ``scheduler``'s)
    and hand each outcome to ``finish`` as it completes; returns how the run was described."""
    from distributed import Client

    cluster = None
    try:
        if scheduler is None:
            cluster = _local_cluster(min(jobs, len(todo)))
            client = Client(cluster)
            engine = f"a local cluster of {len(cluster.workers)} processes"
        else:
            client = _connect(scheduler)
            engine = f"the dask cluster at {scheduler}"
        try:
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except TimeoutError:
                raise ValueError(f"{engine}: no worker joined within {CONNECT_TIMEOUT:g} s") from None
            workers = len(client.scheduler_info(n_workers=-1)["workers"])
            _submit_all(client, task, todo, settings, finish)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
    return engine, workers
