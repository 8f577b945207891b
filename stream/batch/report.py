"""A run's documents: the evaluation over every clip, the CSV table (a row per clip and
method, or per clip for extract), and the summary a run's folder holds."""

from __future__ import annotations

from typing import Any

from stream.batch.engine import BatchRun
from stream.evaluation.evaluate import summarize, summarize_latency
from stream.evaluation.results import ClipFailure, ClipResult, Evaluation

__all__ = ["EVALUATE_COLUMNS", "EXTRACT_COLUMNS", "evaluation_of", "summary_of", "table_of"]

EVALUATE_COLUMNS = [
    "file",
    "frames",
    "fps",
    "method",
    "keys",
    "mpjpe_pct",
    "mpjpe_rot_pct",
    "coverage_pct",
    "ratio_to_optimal",
    "rmse",
    "ratio_to_uniform",
    "error",
]
EXTRACT_COLUMNS = ["file", "frames", "fps", "method", "k", "pca_dims", "keyframes", "error"]


def evaluation_of(run: BatchRun) -> Evaluation:
    """What ``kfm evaluate --json`` writes, over every clip of an evaluate run (reused ones too)."""
    s = run.settings
    clips = tuple(ClipResult.from_json(o.result) for o in run.outcomes if o.result is not None)
    return Evaluation(
        methods=tuple(s["methods"]),
        k=s["k"] if s["ratio"] is None else None,
        ratio=s["ratio"],
        stream_config={"max_latency": s["max_latency"], "key_error": s["key_error"]},
        clips=clips,
        summary=summarize(clips) if clips else {},
        failed=tuple(ClipFailure(str(o.clip.path), o.error) for o in run.failed if o.error is not None),
        latency=summarize_latency(clips),
    )


def table_of(run: BatchRun) -> tuple[list[str], list[list[Any]]]:
    """The CSV's header and rows, in the order the clips were named; a failed clip is one row
    with its error."""
    rows: list[list[Any]] = []
    if run.kind == "evaluate":
        for o in run.outcomes:
            if o.result is None:
                rows.append([str(o.clip.path)] + [""] * (len(EVALUATE_COLUMNS) - 2) + [o.error])
                continue
            c = ClipResult.from_json(o.result)
            for name, m in c.methods.items():
                rows.append(
                    [
                        c.file,
                        c.frames,
                        c.fps,
                        name,
                        m.keys,
                        _cell(m.mpjpe_pct),
                        _cell(m.mpjpe_rot_pct),
                        _cell(m.coverage_pct),
                        _cell(m.ratio_to_optimal),
                        _cell(m.rmse),
                        _cell(m.ratio_to_uniform),
                        m.error or "",
                    ]
                )
        return EVALUATE_COLUMNS, rows
    for o in run.outcomes:
        if o.result is None:
            rows.append([str(o.clip.path)] + [""] * (len(EXTRACT_COLUMNS) - 2) + [o.error])
            continue
        r = o.result
        rows.append(
            [
                r["file"],
                r["frames"],
                r["fps"],
                r["method"],
                r["k"],
                r.get("pca_dims", ""),  # the thesis methods'
                " ".join(str(k["seq"]) for k in r["keyframes"]),
                "",
            ]
        )
    return EXTRACT_COLUMNS, rows


def _cell(x: float | None) -> Any:
    return "" if x is None else x


def summary_of(run: BatchRun) -> dict[str, Any]:
    """``summary.json``: the kind, settings, counts, the engine, the seconds, every failure's line,
    and for evaluate the per-method summary."""
    doc: dict[str, Any] = {
        "kind": run.kind,
        "settings": run.settings,
        **run.counts,
        "engine": run.engine,
        "workers": run.workers,
        "seconds": round(run.seconds, 3),
        "failures": [{"file": str(o.clip.path), "error": o.error} for o in run.failed],
    }
    if run.kind == "evaluate":
        doc["summary"] = evaluation_of(run).to_json()["summary"]
    return doc
