"""numba, when it is there: the optional compiler of the live path's scalar loops.

``pip install 'keyframe-mocap[fast]'`` installs it; ``KFM_NUMBA=0`` in the environment turns it off.
Each compiled loop has a numpy twin that gives the same bits, and runs when :data:`AVAILABLE` is
false: :mod:`stream.live.recursion` (the keyer's loop) and :mod:`stream.features.lri_frame` (the
LRI features of one frame). Compiled functions are cached by numba beside their module.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

__all__ = ["AVAILABLE", "compiled"]


def _numba() -> Any:
    if os.environ.get("KFM_NUMBA", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


_NB = _numba()
#: Whether numba is installed and not turned off by ``KFM_NUMBA=0``.
AVAILABLE = _NB is not None


def compiled(*functions: Callable) -> tuple[Callable, ...]:
    """The functions compiled (``njit``, cached, no fast-math: IEEE operations in the order written),
    in order, so that each may call those before it; the functions themselves without numba."""
    if _NB is None:
        return functions
    jit = _NB.njit(cache=True)
    return tuple(jit(f) for f in functions)
