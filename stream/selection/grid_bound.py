"""An upper bound of the exact optimum's error for few keys on a long clip (:mod:`stream.selection.optimum`):
the error of real keys, the best on a grid of frames, then moved frame by frame near where they are.
Pure numpy.

The tighter the bound, the fewer segments the optimum has to look at: every pair whose least
possible error passes it is left out. On the shared set's joined 36,000 frames, the best keys on a
grid of 256 frames are 2.7% above the optimum for 2 keys and 3.1% for 10 (for 2, in another basin:
frames 1128 and 32007 against 2853 and 33058), on 1,024 frames 0.46% and 0.50%; each key then moved
within a grid step of itself, the others' moves considered with it (a programme over one layer of
frames per key), they are the optimum's own error for both. Any keys give a bound: how close it
comes decides only the optimum's speed, never its keys.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from stream.selection.interpolation import total_squared_error
from stream.selection.segment_cost import Prefix, factors, pair_costs, prefix_sums

__all__ = ["GRID_KEYS", "grid_upper"]

#: Keys on this many frames of a grid bound the optimum of few keys on a long clip.
GRID_KEYS = 1024


def grid_upper(
    X: NDArray,
    prefix: Prefix,
    head: NDArray,
    tail: NDArray,
    wanted: tuple[int, ...],
    to_end: bool = True,
    move: bool = True,
) -> dict[int, float]:
    """Each count's least error found (ending anywhere, and with ``to_end`` at the last frame: the larger)
    among keys on a grid of about :data:`GRID_KEYS` frames (the last one included), each then moved
    (:func:`_moved`; not without ``move``), in float64 from those keys: an upper bound of the optimum's.

    ``X`` (T, D) poses, ``prefix`` their sums at times 0, 1, ..., ``head`` and ``tail`` (T,) the
    errors of the frames before a first key and after a last one holding its pose."""
    T = len(X)
    step = math.ceil(T / GRID_KEYS)
    g = np.unique(np.r_[np.arange(0, T, step), T - 1])
    tau = np.arange(T, dtype=np.float64)
    f = factors(X, tau, prefix, g)
    C = pair_costs(f.left, f.scal, f.right, f.right2, f.cscal)  # (G, G), every frame between counted
    E, back = head[g], np.zeros((wanted[-1] + 1, len(g)), dtype=np.intp)
    upper = {}
    for m in range(1, wanted[-1] + 1):
        if m > 1:
            vals = E[:, None] + C
            back[m] = np.argmin(vals, axis=0)
            E = vals[back[m], np.arange(len(g))]
        if m in wanted:
            errors = []
            for end, at_end in ((int(np.argmin(E + tail[g])), False), (len(g) - 1, True))[: 1 + to_end]:
                if not np.isfinite(E[end]):
                    errors.append(np.inf)
                    continue
                keys = [end]
                for level in range(m, 1, -1):
                    keys.append(int(back[level, keys[-1]]))
                chosen = g[keys[::-1]]
                errors.append(
                    _moved(X, tau, head, tail, chosen, step, at_end) if move else total_squared_error(X, chosen)
                )
            upper[m] = max(errors)
    return upper


def _moved(X: NDArray, tau: NDArray, head: NDArray, tail: NDArray, keys: NDArray, step: int, to_end: bool) -> float:
    """The least error found by moving the sorted ``keys`` (m,): each within ``step`` frames of
    itself on a stride of about a fifth of that, then each within that stride frame by frame, the
    last one staying the last frame when ``to_end``. Never more than the keys' own error."""
    stride = max(1, step // 5)
    for radius, by in ((step, stride), (stride, 1)):
        moves = np.arange(0, radius + 1, by)
        keys = _best_near(X, tau, head, tail, keys, np.r_[-moves[:0:-1], moves], to_end)
    return total_squared_error(X, keys)


def _best_near(
    X: NDArray, tau: NDArray, head: NDArray, tail: NDArray, keys: NDArray, moves: NDArray, to_end: bool
) -> NDArray:
    """The best keys with key r at ``keys[r] + moves`` (moves hold 0, so no worse than ``keys``):
    the programme over one layer of frames per key, the keys in order (a pair out of order costs
    inf)."""
    T = len(X)
    layers = [np.unique(np.clip(k + moves, 0, T - 1)) for k in keys]
    if to_end:
        layers[-1] = np.array([T - 1])
    E, backs = head[layers[0]], []
    for a, b in zip(layers, layers[1:]):
        # the frames between the two layers' sums, times from the first: the whole clip's prefix
        # sums, large far into a long clip, would lose to cancellation what a move gains
        x = X[a[0] : b[-1] + 1]
        near = prefix_sums(x, tau[: len(x)])
        fa, fb = factors(x, tau, near, a - a[0]), factors(x, tau, near, b - a[0])
        vals = E[:, None] + pair_costs(fa.left, fa.scal, fb.right, fb.right2, fb.cscal)
        backs.append(np.argmin(vals, axis=0))
        E = vals[backs[-1], np.arange(len(b))]
    at = int(np.argmin(E + tail[layers[-1]]))
    out = [at]
    for back in backs[::-1]:
        out.append(int(back[out[-1]]))
    return np.array([layer[i] for layer, i in zip(layers, out[::-1])], dtype=np.intp)
