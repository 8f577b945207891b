"""Keyframe quality of every selector on a motion, measured against the exact optimum.

No I/O here: :func:`evaluate_motion` takes a loaded motion and returns plain
dicts (the JSON of ``kfm evaluate``); :func:`summarize` reduces many clips.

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

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Motion, body_root
from stream.evaluation.metrics import coverage, reconstruction_error, rotation_reconstruction_error
from stream.methods import REGISTRY, get, stream_keys
from stream.selection.selectors import optimal_path, uniform

__all__ = ["METHODS", "PLOT_RATIOS", "evaluate_motion", "select", "stream_keys", "summarize"]

#: every registered method, in registration order, and those that choose their own count (the live processor)
METHODS = tuple(REGISTRY)
STREAM_METHODS = tuple(name for name, m in REGISTRY.items() if m.live)
PLOT_RATIOS = (0.025, 0.05, 0.10, 0.20)


def select(method: str, motion: Motion, k: int, joints: NDArray, stream_config=None) -> NDArray:
    """Sorted keys of one method (the stream methods ignore ``k`` and use ``stream_config``)."""
    return get(method).pick(motion, k, joints, stream_config)


def _number(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


def _measure(motion: Motion, keys: NDArray, joints: NDArray, root: int, optimal_rmse: float) -> dict:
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
    return {
        "keys": int(len(keys)),
        "frames": [int(i) for i in keys],
        "mpjpe": _number(rec.mpjpe),
        "mpjpe_pct": _number(rec.mpjpe_pct),
        "rmse": _number(rec.rmse),
        "max_frame_error": _number(rec.max_frame_error),
        "worst_frame": rec.worst_frame,
        "mpjpe_rot": _number(rot.mpjpe),
        "mpjpe_rot_pct": _number(rot.mpjpe_pct),
        "coverage": _number(c),
        "coverage_pct": _number(100.0 * c / motion.height),
        "ratio_to_optimal": _number(ratio),
    }


def evaluate_motion(
    motion: Motion,
    k: int | None = 5,
    ratio: float | None = None,
    methods=METHODS,
    curve_ratios=(),
    on_method: Callable[[str], None] | None = None,
    stream_config=None,
) -> dict:
    """Every method on one motion at k keys (or ``ratio`` of its frames), and, for each of
    ``curve_ratios``, every method but the stream ones at that ratio.

    Returns ``{"frames", "fps", "unit", "height", "k", "methods": {name: {...}},
    "curve": {ratio: {name: {...}}}}`` with the fields of the module docstring.
    """
    for m in methods:
        get(m)  # ValueError for an unknown name
    T = motion.n_frames
    if T < 2:
        raise ValueError(f"{T} frame(s): nothing to select from")
    joints = np.flatnonzero(~motion.skeleton.end_site)
    root = body_root(motion.skeleton)
    p = motion.positions[:, joints]

    def count(r: float) -> int:
        return int(min(T, max(2, round(r * T))))

    if ratio is None and not 1 <= k <= T:
        raise ValueError(f"-k {k} is more than its {T} frames" if k > T else f"k must be at least 1, not {k}")
    k = count(ratio) if ratio is not None else int(k)
    keys: dict[str, NDArray] = {}
    for m in methods:
        if m in STREAM_METHODS:
            if on_method:
                on_method(m)
            keys[m] = select(m, motion, k, joints, stream_config)
    counts = {k, *(count(r) for r in curve_ratios), *(len(v) for v in keys.values())}
    if on_method:
        on_method("optimal")
    path = optimal_path(p, max(counts))
    opt_rmse = {c: math.sqrt(max(path.cost[c], 0.0) / p[:, :, 0].size) for c in counts}

    def run(m: str, kk: int) -> dict:
        if on_method:
            on_method(m)
        try:
            sel = path.keys(kk) if m == "optimal" else select(m, motion, kk, joints)
        except ValueError as e:  # e.g. K-means with fewer distinct poses than clusters
            return {"keys": kk, "error": str(e)}
        return _measure(motion, sel, joints, root, opt_rmse[kk])

    out = {
        "frames": T,
        "fps": motion.fps,
        "unit": motion.unit,
        "height": _number(motion.height),
        "k": k,
        "methods": {},
        "curve": {},
    }
    for m in methods:
        if m in STREAM_METHODS:
            kk = max(len(keys[m]), 1)
            if not len(keys[m]):  # a stream shorter than the processor's warm-up needs
                out["methods"][m] = {"keys": 0, "error": "the live processor emitted no keyframes"}
                continue
            r = _measure(motion, keys[m], joints, root, opt_rmse[kk])
            u = reconstruction_error(motion.positions, uniform(T, kk), motion.height, joints).rmse
            r.update(
                optimal_rmse=_number(opt_rmse[kk]),
                uniform_rmse=_number(u),
                ratio_to_uniform=_number(r["rmse"] / u if u > 0 else math.inf),
                keys_per_second=_number(len(keys[m]) / max(motion.duration, 1.0 / motion.fps)),
            )
            out["methods"][m] = r
        else:
            out["methods"][m] = run(m, k)
    for ratio_ in curve_ratios:
        kk = count(ratio_)
        out["curve"][str(ratio_)] = {
            m: (out["methods"][m] if kk == k else run(m, kk)) for m in methods if m not in STREAM_METHODS
        }
    return out


def summarize(clips: list[dict]) -> dict:
    """Median and mean over clips, per method, of keys, mpjpe_pct, mpjpe_rot_pct, coverage_pct and
    ratio_to_optimal (and, for the stream methods, ratio_to_uniform and on how many clips
    they beat uniform sampling with as many keys)."""
    names = []
    for c in clips:
        names += [m for m in c["methods"] if m not in names]
    summary = {}
    for m in names:
        rows = [c["methods"][m] for c in clips if m in c["methods"] and "error" not in c["methods"][m]]
        s = {"clips": len(rows)}
        fields = ["keys", "mpjpe_pct", "mpjpe_rot_pct", "coverage_pct", "ratio_to_optimal"]
        if m in STREAM_METHODS:
            fields += ["ratio_to_uniform", "keys_per_second"]
            s["beats_uniform"] = sum(1 for r in rows if r["rmse"] < r["uniform_rmse"])
        for f in fields:
            v = np.array([r[f] for r in rows if r.get(f) is not None], dtype=float)
            s[f] = {
                "median": _number(float(np.median(v))) if len(v) else None,
                "mean": _number(float(v.mean())) if len(v) else None,
            }
        summary[m] = s
    return summary
