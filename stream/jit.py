"""numba, when it is there: the optional compiler of the live path's scalar loops.

``pip install 'keyframe-mocap[fast]'`` installs it; ``KFM_NUMBA=0`` in the environment turns it off.
Each compiled loop has a numpy twin that gives the same bits, and runs when :data:`AVAILABLE` is
false: :mod:`stream.live.recursion` (the keyer's loop), :mod:`stream.features.lri_frame` (the LRI
features of one frame) and :mod:`stream.selection.window_cost` (the sums of the exact optimum's
costs, on a band of at least 100M pairs); :mod:`stream.selection.priced` (the exact optimum's bound
for many keys on a long clip) has the optimum's programme on a band as its twin instead, the same
keys. numba is imported, and the loops compiled or loaded from its cache (beside their module), at
their first use, which the live warm-up makes: a command that never runs them (``kfm replay``,
``kfm extract`` on a clip of up to 10,000 frames) does not pay numba's import.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Any

__all__ = ["AVAILABLE", "compile_in"]

#: Whether numba is installed and not turned off by ``KFM_NUMBA=0`` (found without importing it).
AVAILABLE = os.environ.get("KFM_NUMBA", "1") != "0" and importlib.util.find_spec("numba") is not None


_DONE: set[str] = set()  # the modules whose loops are compiled in this process


def compile_in(namespace: dict[str, Any], names: tuple[str, ...]) -> None:
    """Replace each function ``namespace[name]`` (a module's globals) by itself compiled (``njit``,
    cached, no fast-math: IEEE operations in the order written), before the first call of any of
    them, so that each finds the others compiled. Once per module: a loop's entry calls it every
    time, and later calls return at once."""
    module = namespace["__name__"]
    if module in _DONE:
        return
    import numba

    jit = numba.njit(cache=True)
    for name in names:
        namespace[name] = jit(namespace[name])
    _DONE.add(module)
