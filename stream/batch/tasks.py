"""What a worker does with one clip: read it by path and return the result as a JSON document.

These run in dask workers (or in-process for ``--jobs 1``), so they take and return plain data:
a path, the run's settings as a dict, and the document ``kfm extract --json`` / ``kfm evaluate
--json`` write for one clip, or ``{"error": line}``. BLAS and OpenMP are held to one thread, in
every process alike, so a clip gives the same numbers whichever process runs it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["TASKS", "evaluate_clip", "extract_clip"]


def _where() -> str:
    """`` (on worker ADDRESS)`` inside a dask worker, else empty."""
    try:
        from distributed import get_worker

        return f" (on worker {get_worker().address})"
    except (ImportError, ValueError):
        return ""


def _guarded(work: Callable[[], dict[str, Any]], path: str) -> dict[str, Any]:
    """``work()``'s document, under one BLAS thread; what it raises on bad input as ``{"error": line}``,
    and anything else it raises too (a bug: the run goes on, and the line names the clip, the
    exception and where it was raised, instead of the worker's whole traceback)."""
    from replay.errors import MocapFormatError
    from stream.live.model import one_thread

    try:
        with one_thread():
            return work()
    except MocapFormatError as e:
        return {"error": f"{e}{_where()}"}
    except (ValueError, OSError) as e:
        return {"error": f"{path}: {e}{_where()}"}
    except Exception as e:  # not bad input but a bug: one line, the run goes on
        import traceback

        frame = traceback.extract_tb(e.__traceback__)[-1]
        where = f"{frame.filename.rsplit('/', 1)[-1]}:{frame.lineno}"
        return {"error": f"{path}: {type(e).__name__} at {where}: {e} (a bug, please report it){_where()}"}


def _load(path: str, settings: dict[str, Any]):
    """The clip, with the run's ``asf`` (for AMC trials) and ``fps`` (AMC files carry none; for a BVH
    it overrides the file's), if given."""
    from replay import load_motion

    return load_motion(
        path, asf=None if path.lower().endswith(".bvh") else settings.get("asf"), fps=settings.get("fps")
    )


def extract_clip(path: str, settings: dict[str, Any]) -> dict[str, Any]:
    """The keyframes of one clip: ``settings`` method, k or ratio, seed (and asf, fps)."""

    def work() -> dict[str, Any]:
        from stream.methods import keyframes_document

        m = _load(path, settings)
        k = settings["k"]
        if k is None:
            k = int(min(m.n_frames, max(2, round(settings["ratio"] * m.n_frames))))
        elif k > m.n_frames:
            raise ValueError(f"-k {k} is more than its {m.n_frames} frames")
        doc = keyframes_document(
            m, settings["method"], k, seed=settings["seed"], file=path, ends=settings.get("ends", False)
        )
        return {"result": doc}

    return _guarded(work, path)


def evaluate_clip(path: str, settings: dict[str, Any]) -> dict[str, Any]:
    """Every method of ``settings`` (k or ratio, methods, curve_ratios, max_latency, key_error,
    latencies) on one clip, against the exact optimum."""

    def work() -> dict[str, Any]:
        from stream.evaluation.evaluate import evaluate_file
        from stream.evaluation.results import ClipFailure
        from stream.live.config import ProcessorConfig
        from stream.live.selector import ErrorParams

        params = ErrorParams(key_error=settings["key_error"])
        config = ProcessorConfig(selector=params, max_latency=settings["max_latency"])
        result = evaluate_file(
            path,
            settings["k"],
            settings["ratio"],
            settings["methods"],
            settings["curve_ratios"],
            config,
            latencies=settings.get("latencies", ()),
            asf=settings.get("asf"),
            fps=settings.get("fps"),
        )
        if isinstance(result, ClipFailure):
            return {"error": f"{result.error}{_where()}"}
        return {"result": result.to_json()}

    return _guarded(work, path)


#: The batch commands' tasks, by kind.
TASKS: dict[str, Callable[[str, dict[str, Any]], dict[str, Any]]] = {"extract": extract_clip, "evaluate": evaluate_clip}
