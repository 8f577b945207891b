"""Tables and the figure of ``kfm evaluate``: text from the results of :mod:`stream.evaluation.results`,
and a matplotlib figure (matplotlib is an optional extra: ``pip install kfm[plot]``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from stream.evaluation.evaluate import STREAM_METHODS
from stream.evaluation.results import ClipResult, MethodSummary, Stat

__all__ = ["COLUMNS", "clip_table", "latency_table", "plot_curves", "plot_latency", "summary_table"]

#: What each column of a clip's table is: the CLI prints it once, under the tables.
COLUMNS = (
    "MPJPE: mean per-joint position error of the motion rebuilt by interpolating between the keys; RMSE: "
    "its root mean square; worst: the worst frame's mean error (in mm, or in the file's unit when it has "
    "no known size); % height: MPJPE in % of body height; rot %: the same with the keys played back as "
    "joint rotations (slerped), as an animation tool would; cover %: mean distance from a pose to the nearest "
    "key pose, in % of height; x optimum: RMSE over the exact optimum's with as many keys (1 is the best)"
)


def _f(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


#: A file's unit as a sentence names it.
UNIT_WORDS = {
    "m": "metres",
    "cm": "centimetres",
    "mm": "millimetres",
    "in": "inches",
    "cmu": "CMU units (inches / 0.45)",
}


def clip_table(name: str, clip: ClipResult) -> str:
    """One clip: a row per method; distances in mm when the file's unit is known (:data:`COLUMNS`)."""
    scale, unit = (1000.0 * clip.metres_per_unit, "mm") if clip.metres_per_unit else (1.0, clip.unit)
    height = f"{_f(clip.height * scale if clip.height else None, '.4g')} {unit}"
    if unit == "mm" and clip.unit not in ("m", "mm"):
        height += f" (the file is in {UNIT_WORDS.get(clip.unit, clip.unit)})"
    lines = [
        f"{name}: {clip.frames} frames at {clip.fps:g} fps, height {height}, k={clip.k}",
        f"  {'method':<17}{'keys':>6}{f'MPJPE {unit}':>10}{'% height':>10}{f'RMSE {unit}':>10}{f'worst {unit}':>10}"
        f"{'rot %':>8}{'cover %':>9}{'x optimum':>11}",
    ]

    def mm(x):
        return None if x is None else x * scale

    for m, r in clip.methods.items():
        if r.error is not None:
            lines.append(f"  {m:<17}{r.keys:>6}  failed: {r.error}")
            continue
        extra = ""
        if r.live and r.optimal_rmse and r.uniform_rmse is not None:
            extra = f"   (uniform with as many keys: x{_f(r.uniform_rmse / r.optimal_rmse, '.2f')})"
        lines.append(
            f"  {m:<17}{r.keys:>6}{_f(mm(r.mpjpe), '.1f'):>10}{_f(r.mpjpe_pct, '.2f'):>10}"
            f"{_f(mm(r.rmse), '.1f'):>10}{_f(mm(r.max_frame_error), '.1f'):>10}{_f(r.mpjpe_rot_pct, '.2f'):>8}"
            f"{_f(r.coverage_pct, '.2f'):>9}"
            f"{_f(r.ratio_to_optimal, '.3f'):>11}{extra}"
        )
    return "\n".join(lines)


def summary_table(summary: dict[str, MethodSummary], n_clips: int) -> str:
    """Median and mean over clips per method."""
    lines = [
        f"summary over {n_clips} clip{'s' * (n_clips != 1)}: median (mean)",
        f"  {'method':<17}{'keys':>14}{'MPJPE % height':>18}{'rotation space %':>18}{'coverage %':>18}"
        f"{'x optimum':>18}",
    ]

    def mm(s: Stat, spec: str) -> str:
        return f"{_f(s.median, spec)} ({_f(s.mean, spec)})"

    for m, s in summary.items():
        st = s.stats
        lines.append(
            f"  {m:<17}{mm(st['keys'], '.1f'):>14}{mm(st['mpjpe_pct'], '.2f'):>18}"
            f"{mm(st['mpjpe_rot_pct'], '.2f'):>18}{mm(st['coverage_pct'], '.2f'):>18}"
            f"{mm(st['ratio_to_optimal'], '.3f'):>18}"
        )
    for m, s in summary.items():
        if s.beats_uniform is not None:
            lines.append(
                f"  {m}: {_f(s.stats['keys_per_second'].median, '.2f')} keys/s; beats uniform sampling with as "
                f"many keys on {s.beats_uniform} of {s.clips} clips; x uniform "
                f"{mm(s.stats['ratio_to_uniform'], '.3f')}"
            )
    return "\n".join(lines)


def latency_table(latency: dict[str, dict[str, MethodSummary]]) -> str:
    """The stream methods at each delay bound: RMSE over the optimum's with as many keys,
    median (90th percentile), keys per second and clips beating uniform keys."""
    methods: list[str] = []
    for ms in latency.values():
        methods += [m for m in ms if m not in methods]
    lines = [
        "the stream methods at each --max-latency: x optimum, median (90th percentile); keys/s; "
        "clips beating uniform keys",
        f"  {'bound':>7}" + "".join(f"{m:>34}" for m in methods),
    ]
    for bound, ms in latency.items():
        cells = []
        for m in methods:
            s = ms.get(m)
            if s is None or not s.clips:
                cells.append(f"{'-':>34}")
                continue
            r, kps = s.stats["ratio_to_optimal"], s.stats["keys_per_second"]
            text = f"{_f(r.median, '.3f')} ({_f(r.p90, '.2f')}) {_f(kps.median, '.2f')}/s {s.beats_uniform}/{s.clips}"
            cells.append(f"{text:>34}")
        lines.append(f"  {float(bound):>6g}s" + "".join(cells))
    return "\n".join(lines)


def plot_latency(latency: dict[str, dict[str, MethodSummary]], out: str | Path, title: str = "") -> None:
    """RMSE over the optimum's (with as many keys) against the delay bound, medians over clips:
    one line per stream method, and uniform keys with the error selector's count as the reference."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("--latency-plot needs matplotlib: pip install 'kfm[plot]' (make eval installs it)") from None
    bounds = [float(b) for b in latency]
    methods: list[str] = []
    for ms in latency.values():
        methods += [m for m in ms if m not in methods]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)

    def series(m: str, stat: str) -> list[float]:
        out = []
        for ms in latency.values():
            value = ms[m].stats[stat].median if m in ms else None
            out.append(float("nan") if value is None else value)
        return out

    from stream.methods import REGISTRY

    for m in methods:
        summary = REGISTRY[m].summary if m in REGISTRY else ""
        ax.plot(bounds, series(m, "ratio_to_optimal"), marker="o", label=f"{m} ({summary})" if summary else m)
    if "error" in methods:
        ax.plot(
            bounds,
            series("error", "uniform_to_optimal"),
            ls="--",
            color="gray",
            label="uniform keys, as many as error",
        )
    ax.axhline(1.0, color="black", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")  # the live error selector's few per cent and the thesis rule's few times, both legible
    ticks = [t for t in (1.0, 1.05, 1.1, 1.25, 1.5, 2.0, 3.0, 4.0) if t <= ax.get_ylim()[1]]
    ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.set_xticks(bounds, [f"{b:g}" for b in bounds])
    ax.set_xlabel("--max-latency, s")
    ax.set_ylabel("RMSE / optimum's RMSE with as many keys (median)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    if title:
        ax.set_title(title)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_curves(clips: Sequence[ClipResult], out: str | Path, title: str = "") -> None:
    """Error against keyframe ratio per method (medians over clips): MPJPE in % of body
    height, and RMSE over the optimum's; the stream methods, which choose their own count,
    as one point per clip."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("--plot needs matplotlib: pip install 'kfm[plot]' (make eval installs it)") from None
    import numpy as np

    ratios = sorted({float(r) for c in clips for r in c.curve})
    methods = list(clips[0].curve[next(iter(clips[0].curve))]) if ratios else []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for m in methods:

        def med(field):
            return [
                np.median(
                    [
                        getattr(c.curve[str(r)][m], field)
                        for c in clips
                        if m in c.curve.get(str(r), {}) and c.curve[str(r)][m].ok
                    ]
                )
                for r in ratios
            ]

        axes[0].plot(np.array(ratios) * 100, med("mpjpe_pct"), marker="o", label=m)
        axes[1].plot(np.array(ratios) * 100, med("ratio_to_optimal"), marker="o", label=m)
    live_styles = (("black", "x"), ("tab:gray", "+"), ("tab:brown", "1"), ("tab:olive", "2"))
    for m, (colour, marker) in zip(STREAM_METHODS, live_styles):
        pts = [
            (c.methods[m].keys / c.frames * 100, c.methods[m].mpjpe_pct, c.methods[m].ratio_to_optimal)
            for c in clips
            if m in c.methods and c.methods[m].ok
        ]
        if pts:
            x, y, r = np.array(pts).T
            axes[0].scatter(x, y, marker=marker, color=colour, label=f"{m} (per clip, its own count)")
            axes[1].scatter(x, r, marker=marker, color=colour, label=f"{m} (per clip, its own count)")
    for ax, label in zip(axes, ("MPJPE, % of body height (median over clips)", "RMSE / optimum's RMSE (median)")):
        ax.set_xscale("log")
        ax.set_xlabel("keyframes, % of frames")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    from matplotlib.ticker import ScalarFormatter

    for ax in axes:
        ax.set_yscale("log")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(ScalarFormatter())
            axis.set_minor_formatter(ScalarFormatter() if axis is ax.yaxis and ax is axes[1] else plt.NullFormatter())
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.savefig(out, dpi=110)
    plt.close(fig)
