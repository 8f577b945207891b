"""Keyframe selection methods by name: one registry that ``kfm evaluate``, its report and the CLI read.

A :class:`Method` picks sorted key frame indices of a motion. Offline methods take the number of
keys ``k``; live ones (the live processor with one of its selectors) choose their own count and take
a :class:`~stream.live.processor.ProcessorConfig` instead. A new selector is one :func:`register` call.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Motion
from stream.selection.selectors import greedy, minimax, optimal, uniform

__all__ = ["Method", "REGISTRY", "get", "register", "stream_keys"]

#: ``pick(motion, k, joints, config) -> keys``: joints are the ones measured (not end sites), config the
#: live processor's (None: its defaults); offline methods ignore config, live ones ignore k.
Pick = Callable[[Motion, int, NDArray, object], NDArray]


@dataclass(frozen=True)
class Method:
    name: str
    pick: Pick
    live: bool = False  # chooses its own number of keys (the live processor)
    summary: str = ""


REGISTRY: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add a method (its name must be new); returns it."""
    if method.name in REGISTRY:
        raise ValueError(f"method {method.name!r} is registered already")
    REGISTRY[method.name] = method
    return method


def get(name: str) -> Method:
    """The method called ``name``; ValueError lists the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(REGISTRY)}") from None


def stream_keys(motion: Motion, selector: str = "error", config=None, commit_rule: str | None = None) -> NDArray:
    """The keyframes the live processor emits on ``motion`` fed in one go (the events do
    not depend on batching), with ``config`` (a :class:`~stream.live.processor.ProcessorConfig`,
    default the defaults), ``selector`` and, if given, the error selector's ``commit_rule``."""
    from stream.live.events import KeyframeEvent
    from stream.live.processor import KeyframeProcessor, ProcessorConfig

    # candidates do not change the committed keys
    config = replace(config or ProcessorConfig(), selector=selector, candidates=False)
    if commit_rule is not None:
        config = replace(config, commit_rule=commit_rule)
    proc = KeyframeProcessor(motion.skeleton, motion.fps, config=config)
    events = proc.learn_many(motion.positions) + proc.flush()
    return np.unique(np.array([e.seq for e in events if isinstance(e, KeyframeEvent)], dtype=np.intp))


def _thesis(features: str) -> Pick:
    def pick(motion: Motion, k: int, joints: NDArray, config) -> NDArray:
        from stream.selection.clustering import extract_keyframes

        return extract_keyframes(motion, k=k, features=features).indices

    return pick


register(Method("optimal", lambda m, k, j, c: optimal(m.positions[:, j], k), summary="the exact least-squares keys"))
register(Method("uniform", lambda m, k, j, c: uniform(m.positions, k), summary="evenly spaced"))
register(Method("greedy", lambda m, k, j, c: greedy(m.positions[:, j], k), summary="Lim-Thalmann curve simplification"))
register(Method("minimax", lambda m, k, j, c: minimax(m.positions[:, j], k), summary="Salient-Poses-style minimax"))
register(Method("thesis-lri", _thesis("lri"), summary="the thesis pipeline on LRI features"))
register(Method("thesis-cartesian", _thesis("cartesian"), summary="the thesis pipeline on Cartesian positions"))
register(Method("stream", lambda m, k, j, c: stream_keys(m, "error", c), live=True, summary="live, error selector"))
register(
    Method(
        "stream-newest",
        lambda m, k, j, c: stream_keys(m, "error", c, "newest"),
        live=True,
        summary="live, error selector, the earlier commit rule",  # --commit newest
    )
)
register(
    Method("stream-thesis", lambda m, k, j, c: stream_keys(m, "thesis", c), live=True, summary="live, thesis rule")
)
