"""The typed results of ``kfm evaluate``: per method, per clip, the summary and the whole run.

Each has ``to_json()`` (the objects ``kfm evaluate --json`` writes, key order
included) and ``from_json()`` (reads them back). Numbers are rounded to six
decimals; a value that is not finite is ``None`` (JSON ``null``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ClipFailure", "ClipResult", "Evaluation", "MethodResult", "MethodSummary", "Stat", "number"]

#: What a method's result reports, in the order of the JSON object.
MEASURES = (
    "mpjpe",
    "mpjpe_pct",
    "rmse",
    "max_frame_error",
    "worst_frame",
    "mpjpe_rot",
    "mpjpe_rot_pct",
    "coverage",
    "coverage_pct",
    "ratio_to_optimal",
)
#: What a live method (one that chooses its own number of keys) reports besides.
LIVE_MEASURES = ("optimal_rmse", "uniform_rmse", "ratio_to_uniform", "keys_per_second")
#: The measures summarised over clips, for every method and for the live ones besides.
SUMMARISED = ("keys", "mpjpe_pct", "mpjpe_rot_pct", "coverage_pct", "ratio_to_optimal")
LIVE_SUMMARISED = ("ratio_to_uniform", "keys_per_second", "uniform_to_optimal")


def number(x: float) -> float | None:
    """``x`` rounded to six decimals, or None when it is not finite."""
    return None if not math.isfinite(x) else round(float(x), 6)


@dataclass(frozen=True)
class MethodResult:
    """One method's keys on one clip and their quality (the fields of
    :mod:`stream.evaluation.evaluate`), or the ``error`` that stopped it.

    ``frames`` the keys (0-based); errors in file units (``_pct``: % of body
    height); ``worst_frame`` the frame of ``max_frame_error``; ``live``: a
    method that chose its own count, which also reports the optimum's and
    uniform sampling's RMSE with as many keys, and its keys per second.
    """

    keys: int
    frames: tuple[int, ...] = ()
    mpjpe: float | None = None
    mpjpe_pct: float | None = None
    rmse: float | None = None
    max_frame_error: float | None = None
    worst_frame: int | None = None
    mpjpe_rot: float | None = None
    mpjpe_rot_pct: float | None = None
    coverage: float | None = None
    coverage_pct: float | None = None
    ratio_to_optimal: float | None = None
    live: bool = False
    optimal_rmse: float | None = None
    uniform_rmse: float | None = None
    ratio_to_uniform: float | None = None
    keys_per_second: float | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def uniform_to_optimal(self) -> float | None:
        """A live method's reference: uniform sampling's RMSE over the optimum's, with as many keys."""
        if self.uniform_rmse is None or not self.optimal_rmse:
            return None
        return number(self.uniform_rmse / self.optimal_rmse)

    def to_json(self) -> dict[str, Any]:
        if self.error is not None:
            return {"keys": self.keys, "error": self.error}
        out: dict[str, Any] = {"keys": self.keys, "frames": list(self.frames)}
        out.update((name, getattr(self, name)) for name in MEASURES)
        if self.live:
            out.update((name, getattr(self, name)) for name in LIVE_MEASURES)
        return out

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> MethodResult:
        if "error" in obj:
            return cls(keys=int(obj["keys"]), error=str(obj["error"]))
        live = "uniform_rmse" in obj
        names = MEASURES + (LIVE_MEASURES if live else ())
        return cls(keys=int(obj["keys"]), frames=tuple(obj["frames"]), live=live, **{n: obj[n] for n in names})


@dataclass(frozen=True)
class ClipResult:
    """Every method on one clip: ``frames`` at ``fps``, body ``height`` in ``unit``, ``k`` the
    keys asked for; ``methods`` by name; ``curve`` by keyframe ratio (as text, ``"0.05"``),
    the methods that take a count at that ratio; ``latency`` by delay bound (seconds, as text,
    ``"0.25"``), the live methods run with that ``--max-latency``."""

    file: str
    frames: int
    fps: float
    unit: str
    height: float | None
    k: int
    methods: dict[str, MethodResult]
    curve: dict[str, dict[str, MethodResult]] = field(default_factory=dict)
    latency: dict[str, dict[str, MethodResult]] = field(default_factory=dict)
    metres_per_unit: float | None = None  # the file unit's size, so tables can say metres

    def to_json(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "frames": self.frames,
            "fps": self.fps,
            "unit": self.unit,
            "height": self.height,
            "metres_per_unit": self.metres_per_unit,
            "k": self.k,
            "methods": {m: r.to_json() for m, r in self.methods.items()},
            "curve": {ratio: {m: r.to_json() for m, r in rs.items()} for ratio, rs in self.curve.items()},
            "latency": {bound: {m: r.to_json() for m, r in rs.items()} for bound, rs in self.latency.items()},
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> ClipResult:
        return cls(
            file=obj["file"],
            frames=obj["frames"],
            fps=obj["fps"],
            unit=obj["unit"],
            height=obj["height"],
            metres_per_unit=obj.get("metres_per_unit"),
            k=obj["k"],
            methods={m: MethodResult.from_json(r) for m, r in obj["methods"].items()},
            curve={ratio: {m: MethodResult.from_json(r) for m, r in rs.items()} for ratio, rs in obj["curve"].items()},
            latency={
                bound: {m: MethodResult.from_json(r) for m, r in rs.items()}
                for bound, rs in obj.get("latency", {}).items()
            },
        )


@dataclass(frozen=True)
class ClipFailure:
    """A clip that could not be evaluated: its file and the one-line reason."""

    file: str
    error: str

    def to_json(self) -> dict[str, Any]:
        return {"file": self.file, "error": self.error}


@dataclass(frozen=True)
class Stat:
    """Median, mean and 90th percentile over clips (None when no clip has the value)."""

    median: float | None
    mean: float | None
    p90: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"median": self.median, "mean": self.mean, "p90": self.p90}


@dataclass(frozen=True)
class MethodSummary:
    """One method over ``clips`` clips (those where it did not fail): a :class:`Stat` per
    summarised measure; for a live method, on how many clips it ``beats_uniform`` sampling
    with as many keys (None for the others)."""

    clips: int
    stats: dict[str, Stat]
    beats_uniform: int | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"clips": self.clips}
        if self.beats_uniform is not None:
            out["beats_uniform"] = self.beats_uniform
        out.update((name, s.to_json()) for name, s in self.stats.items())
        return out


@dataclass(frozen=True)
class Evaluation:
    """A whole ``kfm evaluate`` run: the ``methods`` asked for, ``k`` or ``ratio``, the live
    processor's settings, every clip's result, the summary, the clips that failed and, with
    ``--latencies``, the live methods' summary at each delay bound (seconds, as text)."""

    methods: tuple[str, ...]
    k: int | None
    ratio: float | None
    stream_config: dict[str, float]
    clips: tuple[ClipResult, ...]
    summary: dict[str, MethodSummary]
    failed: tuple[ClipFailure, ...] = ()
    latency: dict[str, dict[str, MethodSummary]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The document ``kfm evaluate --json`` writes."""
        return {
            "methods": list(self.methods),
            "k": self.k,
            "ratio": self.ratio,
            "stream_config": dict(self.stream_config),
            "clips": [c.to_json() for c in self.clips],
            "summary": {m: s.to_json() for m, s in self.summary.items()},
            "failed": [f.to_json() for f in self.failed],
            "latency": {b: {m: s.to_json() for m, s in ms.items()} for b, ms in self.latency.items()},
        }
