"""Keyframe quality of every selector on a motion, measured against the exact optimum.

:func:`evaluate_motion` takes a loaded motion and returns a typed
:class:`~stream.evaluation.results.ClipResult`; :func:`summarize` reduces many
clips; :func:`evaluate_files` reads and evaluates files one after the other and
returns the whole run, whose ``to_json()`` is what ``kfm evaluate --json`` writes.

Errors are measured on the joints that are not end sites, in file units and
in % of body height (so clips in different units compare):

- ``mpjpe``, ``mpjpe_pct``, ``rmse``, ``max_frame_error``: the linear
  reconstruction from the keys (:func:`stream.evaluation.metrics.reconstruction_error`);
- ``mpjpe_rot``, ``mpjpe_rot_pct``: the same MPJPE when the keys are played
  back in rotation space (:func:`stream.evaluation.metrics.rotation_reconstruction_error`);
- ``coverage``, ``coverage_pct``: mean distance of a root-relative pose to the
  nearest root-relative key pose (:func:`stream.evaluation.metrics.coverage`);
- ``ratio_to_optimal``: RMSE over the RMSE of the exact optimum with the same
  number of keys (>= 1; the optimum minimises the squared error, so RMSE is the
  error it is optimal for).

The ``stream`` methods choose their own number of keys; they are compared with
the optimum and with uniform sampling at that number (``optimal_rmse``,
``uniform_rmse``, ``ratio_to_uniform``).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from replay.errors import MocapFormatError
from replay.formats.load import load_motion
from replay.skeleton import Motion, body_root
from stream.evaluation.metrics import coverage, reconstruction_error, rotation_reconstruction_error
from stream.evaluation.results import (
    LIVE_SUMMARISED,
    SUMMARISED,
    ClipFailure,
    ClipResult,
    Evaluation,
    MethodResult,
    MethodSummary,
    Stat,
    number,
)
from stream.live.config import ProcessorConfig
from stream.live.selector import ErrorParams, LatencyError
from stream.methods import REGISTRY, get, stream_keys
from stream.selection.selectors import optimal_path, uniform

__all__ = [
    "METHODS",
    "PLOT_RATIOS",
    "STREAM_METHODS",
    "evaluate_file",
    "evaluate_files",
    "evaluate_motion",
    "select",
    "stream_keys",
    "summarize",
    "summarize_latency",
]

#: every registered method, in registration order, and those that choose their own count (the live processor)
METHODS = tuple(REGISTRY)
STREAM_METHODS = tuple(name for name, m in REGISTRY.items() if m.live)
PLOT_RATIOS = (0.025, 0.05, 0.10, 0.20)


def select(
    method: str, motion: Motion, k: int, joints: NDArray, stream_config: ProcessorConfig | None = None
) -> NDArray:
    """Sorted keys of one method (the stream methods ignore ``k`` and use ``stream_config``)."""
    return get(method).pick(motion, k, joints, stream_config)


def _measure(motion: Motion, keys: NDArray, joints: NDArray, root: int, optimal_rmse: float) -> MethodResult:
    rec = reconstruction_error(motion.positions, keys, motion.height, joints)
    rot = rotation_reconstruction_error(
        motion.skeleton.parents, motion.rotations, motion.translations, motion.positions, keys, motion.height, joints
    )
    cov, _ = coverage(motion.positions, keys, root, joints)
    c = float(cov.mean())
    if optimal_rmse > 0:
        ratio = rec.rmse / optimal_rmse
    else:
        ratio = 1.0 if rec.rmse == 0 else math.inf
    return MethodResult(
        keys=int(len(keys)),
        frames=tuple(int(i) for i in keys),
        mpjpe=number(rec.mpjpe),
        mpjpe_pct=number(rec.mpjpe_pct),
        rmse=number(rec.rmse),
        max_frame_error=number(rec.max_frame_error),
        worst_frame=rec.worst_frame,
        mpjpe_rot=number(rot.mpjpe),
        mpjpe_rot_pct=number(rot.mpjpe_pct),
        coverage=number(c),
        coverage_pct=number(100.0 * c / motion.height),
        ratio_to_optimal=number(ratio),
    )


def _key_count(frames: int, k: int | None, ratio: float | None) -> int:
    """The keys ``k`` or ``ratio`` of ``frames`` ask for (at least 2); ValueError when k does not fit."""
    if ratio is not None:
        return int(min(frames, max(2, round(ratio * frames))))
    if k is None:
        raise ValueError("give k or ratio")
    if not 1 <= k <= frames:
        raise ValueError(f"-k {k} is more than its {frames} frames" if k > frames else f"k must be at least 1, not {k}")
    return int(k)


class _Against:
    """One clip measured against its exact optimum: the optimal path to the largest key count
    asked (one table for every count), and each method's result at a count."""

    def __init__(self, motion: Motion, counts: set[int], on_method: Callable[[str], None] | None) -> None:
        self.motion, self.on_method = motion, on_method
        self.joints = np.flatnonzero(~motion.skeleton.end_site)
        self.root = body_root(motion.skeleton)
        p = motion.positions[:, self.joints]
        if on_method:
            on_method("optimal")
        counts = {c for c in counts if c >= 1}
        self.path = optimal_path(p, max(counts), counts=counts, to_end=False)  # exact at these counts only: faster
        self.opt_rmse = {c: math.sqrt(max(self.path.cost[c], 0.0) / p[:, :, 0].size) for c in counts}

    def offline(self, method: str, k: int) -> MethodResult:
        """An offline method (or the optimum) at ``k`` keys."""
        if self.on_method:
            self.on_method(method)
        try:
            sel = self.path.keys(k) if method == "optimal" else select(method, self.motion, k, self.joints)
        except ValueError as e:  # e.g. K-means with fewer distinct poses than clusters
            return MethodResult(keys=k, error=str(e))
        return _measure(self.motion, sel, self.joints, self.root, self.opt_rmse[k])

    def live(self, sel: NDArray | str) -> MethodResult:
        """A live method's keys (or why it has none), beside the optimum and uniform sampling with as many."""
        if isinstance(sel, str):
            return MethodResult(keys=0, error=sel)
        if not len(sel):  # a stream shorter than the processor's warm-up needs
            return MethodResult(keys=0, error="the live processor emitted no keyframes")
        m, kk = self.motion, len(sel)
        r = _measure(m, sel, self.joints, self.root, self.opt_rmse[kk])
        u = reconstruction_error(m.positions, uniform(m.positions, kk), m.height, self.joints).rmse
        rmse = math.inf if r.rmse is None else r.rmse
        return replace(
            r,
            live=True,
            optimal_rmse=number(self.opt_rmse[kk]),
            uniform_rmse=number(u),
            ratio_to_uniform=number(rmse / u if u > 0 else math.inf),
            keys_per_second=number(kk / max(m.duration, 1.0 / m.fps)),
        )


def evaluate_motion(
    motion: Motion,
    k: int | None = 5,
    ratio: float | None = None,
    methods: Iterable[str] = METHODS,
    curve_ratios: Iterable[float] = (),
    on_method: Callable[[str], None] | None = None,
    stream_config: ProcessorConfig | None = None,
    file: str = "",
    latencies: Iterable[float] = (),
) -> ClipResult:
    """Every method on one motion (read from ``file``) at k keys (or ``ratio`` of its frames);
    for each of ``curve_ratios``, every method but the stream ones at that ratio; for each of
    ``latencies`` (seconds), the stream methods with that ``max_latency``."""
    methods = tuple(methods)
    config = stream_config or ProcessorConfig()
    for m in methods:
        get(m)  # ValueError for an unknown name
    T = motion.n_frames
    if T < 2:
        raise ValueError(f"{T} frame(s): nothing to select from")
    k = _key_count(T, k, ratio)
    # the live methods first (their key counts are theirs), at the bound and at each of the latencies
    joints = np.flatnonzero(~motion.skeleton.end_site)
    live = [m for m in methods if m in STREAM_METHODS]
    runs = [(None, config)] + [(str(b), replace(config, max_latency=float(b))) for b in latencies]
    keys: dict[tuple[str | None, str], NDArray | str] = {}
    for bound, cfg in runs:
        for m in live:
            if on_method:
                on_method(m if bound is None else f"{m} at {bound} s")
            try:
                keys[bound, m] = select(m, motion, k, joints, cfg)
            except LatencyError as e:  # this clip's rate cannot keep the bound: the other methods go on
                keys[bound, m] = str(e)
    counts = {k, *(_key_count(T, None, r) for r in curve_ratios)}
    counts |= {len(v) for v in keys.values() if not isinstance(v, str)}
    against = _Against(motion, counts, on_method)
    results = {m: against.live(keys[None, m]) if m in STREAM_METHODS else against.offline(m, k) for m in methods}
    curve = {}
    for r in curve_ratios:
        kk = _key_count(T, None, r)
        offline = [m for m in methods if m not in STREAM_METHODS]
        curve[str(r)] = {m: (results[m] if kk == k else against.offline(m, kk)) for m in offline}
    return ClipResult(
        file=file,
        frames=T,
        fps=motion.fps,
        unit=motion.unit,
        height=number(motion.height),
        metres_per_unit=motion.metres_per_unit,
        k=k,
        methods=results,
        curve=curve,
        latency={str(bound): {m: against.live(keys[bound, m]) for m in live} for bound, _ in runs[1:]},
    )


def summarize(clips: Iterable[ClipResult], bound: str | None = None) -> dict[str, MethodSummary]:
    """Median, mean and 90th percentile over clips, per method, of keys, mpjpe_pct, mpjpe_rot_pct,
    coverage_pct and ratio_to_optimal (and, for the stream methods, ratio_to_uniform, keys per
    second, uniform sampling's ratio to the optimum, and on how many clips they beat uniform
    sampling with as many keys). With ``bound``, the stream methods at that delay bound."""
    clips = list(clips)
    tables = [c.methods if bound is None else c.latency.get(bound, {}) for c in clips]
    names: list[str] = []
    for t in tables:
        names += [m for m in t if m not in names]
    summary = {}
    for m in names:
        rows = [t[m] for t in tables if m in t and t[m].ok]
        live = m in STREAM_METHODS
        stats = {}
        for f in SUMMARISED + (LIVE_SUMMARISED if live else ()):
            v = np.array([getattr(r, f) for r in rows if getattr(r, f) is not None], dtype=float)
            stats[f] = Stat(
                median=number(float(np.median(v))) if len(v) else None,
                mean=number(float(v.mean())) if len(v) else None,
                p90=number(float(np.percentile(v, 90))) if len(v) else None,
            )
        beats = sum(1 for r in rows if r.rmse is not None and r.uniform_rmse is not None and r.rmse < r.uniform_rmse)
        summary[m] = MethodSummary(clips=len(rows), stats=stats, beats_uniform=beats if live else None)
    return summary


def summarize_latency(clips: Iterable[ClipResult]) -> dict[str, dict[str, MethodSummary]]:
    """:func:`summarize` of the stream methods at each delay bound the clips were run at."""
    clips = list(clips)
    bounds = sorted({b for c in clips for b in c.latency}, key=float)
    return {b: summarize(clips, b) for b in bounds}


def evaluate_file(
    path: str | os.PathLike,
    k: int | None,
    ratio: float | None,
    methods: Iterable[str],
    curve_ratios: Iterable[float],
    stream_config: ProcessorConfig | None = None,
    on_method: Callable[[str], None] | None = None,
    latencies: Iterable[float] = (),
    asf: str | None = None,
    fps: float | None = None,
) -> ClipResult | ClipFailure:
    """:func:`evaluate_motion` on the file at ``path`` (an AMC trial on ``asf`` if given; ``fps``
    its rate, or a BVH's instead of the file's); a file that cannot be read or evaluated is a
    :class:`~stream.evaluation.results.ClipFailure` with its one line (the reader's, or the path and
    the reason)."""
    name = os.fspath(path)
    try:
        motion = load_motion(path, asf=None if name.lower().endswith(".bvh") else asf, fps=fps)
        return evaluate_motion(motion, k, ratio, methods, curve_ratios, on_method, stream_config, name, latencies)
    except (MocapFormatError, ValueError) as e:
        return ClipFailure(name, str(e) if isinstance(e, MocapFormatError) else f"{name}: {e}")


def evaluate_files(
    files: Iterable[str | os.PathLike],
    k: int | None = 5,
    ratio: float | None = None,
    methods: Iterable[str] = METHODS,
    curve_ratios: Iterable[float] = (),
    stream_config: ProcessorConfig | None = None,
    on_method: Callable[[int, str, str], None] | None = None,
    on_clip: Callable[[ClipResult | ClipFailure], None] | None = None,
    latencies: Iterable[float] = (),
) -> Evaluation:
    """:func:`evaluate_motion` on every file, one after the other; a file that cannot be read
    or evaluated is a :class:`~stream.evaluation.results.ClipFailure` and the others go on.

    ``on_method(i, name, method)`` as the i-th file starts (``method`` empty) and as each method
    starts on it, ``on_clip(result)`` as each file ends. Returns what ``kfm evaluate --json``
    writes (:meth:`~stream.evaluation.results.Evaluation.to_json`).
    """
    config = stream_config or ProcessorConfig()
    error_params = config.with_selector("error").selector
    assert isinstance(error_params, ErrorParams)
    methods, curve_ratios = tuple(methods), tuple(curve_ratios)
    clips: list[ClipResult] = []
    failed: list[ClipFailure] = []
    for i, f in enumerate(files):
        name = os.fspath(f)
        report = None
        if on_method is not None:
            base = os.path.basename(name)
            on_method(i, base, "")
            report = functools.partial(on_method, i, base)
        result = evaluate_file(f, k, ratio, methods, curve_ratios, config, report, latencies)
        if isinstance(result, ClipFailure):
            failed.append(result)
        else:
            clips.append(result)
        if on_clip is not None:
            on_clip(result)
    return Evaluation(
        methods=methods,
        k=None if ratio is not None else k,
        ratio=ratio,
        stream_config={"max_latency": config.max_latency, "key_error": error_params.key_error},
        clips=tuple(clips),
        summary=summarize(clips) if clips else {},
        failed=tuple(failed),
        latency=summarize_latency(clips),
    )
