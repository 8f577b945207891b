"""Keyframe selection methods by name: one registry that ``kfm extract``, ``kfm evaluate``, ``kfm export``,
their reports and the CLI read.

A :class:`Method` picks sorted key frame indices of a motion. Offline methods take the number of
keys ``k``; live ones (the live processor with one of its selectors) choose their own count and take
a :class:`~stream.live.processor.ProcessorConfig` instead. The live ones are named as ``kfm monitor
--selector`` names them (``error``, ``thesis``; ``error-newest``: the error selector with the
earlier commit rule); their earlier names (:data:`ALIASES`) are still taken. A new selector is one
:func:`register` call.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Motion
from stream.selection.selectors import greedy, minimax, optimal, uniform

__all__ = [
    "ALIASES",
    "Method",
    "REGISTRY",
    "canonical",
    "get",
    "keyframes_document",
    "pick_keys",
    "register",
    "stream_keys",
    "with_ends",
]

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
#: Earlier names of methods, still taken: the live methods were named after the stream.
ALIASES = {"stream": "error", "stream-newest": "error-newest", "stream-thesis": "thesis"}


def canonical(name: str) -> str:
    """The registered name for ``name`` (an alias is mapped); ValueError lists the known ones."""
    name = ALIASES.get(name, name)
    if name not in REGISTRY:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(REGISTRY)}")
    return name


def register(method: Method) -> Method:
    """Add a method (its name must be new); returns it."""
    if method.name in REGISTRY:
        raise ValueError(f"method {method.name!r} is registered already")
    REGISTRY[method.name] = method
    return method


def get(name: str) -> Method:
    """The method called ``name`` (or one of its :data:`ALIASES`); ValueError lists the known ones."""
    return REGISTRY[canonical(name)]


def stream_keys(motion: Motion, selector: str = "error", config=None, commit_rule: str | None = None) -> NDArray:
    """The keyframes the live processor emits on ``motion`` fed in one go (the events do
    not depend on batching), with ``config`` (a :class:`~stream.live.processor.ProcessorConfig`,
    default the defaults), ``selector`` and, if given, the error selector's ``commit_rule``."""
    from stream.live.events import KeyframeEvent
    from stream.live.processor import KeyframeProcessor, ProcessorConfig
    from stream.live.selector import ErrorParams

    # candidates do not change the committed keys
    config = replace(config or ProcessorConfig(), candidates=None).with_selector(selector)
    if commit_rule is not None:
        params = config.selector
        assert isinstance(params, ErrorParams), "a commit rule is the error selector's"
        config = replace(config, selector=replace(params, commit_rule=commit_rule))
    proc = KeyframeProcessor(motion.skeleton, motion.fps, config=config)
    events = proc.learn_many(motion.positions) + proc.flush()
    return np.unique(np.array([e.seq for e in events if isinstance(e, KeyframeEvent)], dtype=np.intp))


def keyframes_document(m: Motion, method: str, k: int, seed: int = 0, file: str = "", ends: bool = False) -> dict:
    """The document ``kfm extract --json`` writes for one motion: its keyframes by ``method``
    (``seq``, ``time``; the thesis methods add ``cluster``, ``cluster_size`` and ``score``); with
    ``ends`` the first and last frame are keys (:func:`pick_keys`; ``"ends": true``, and a
    thesis method's end keys that are not its own carry no cluster)."""
    if method.startswith("thesis-"):
        from stream.selection.clustering import extract_keyframes

        features = method.split("-", 1)[1]
        result = extract_keyframes(m, k=k, features=features, seed=seed)
        doc = {"method": method, **result.to_json(file, m)}
        if ends and m.n_frames:
            own = {key["seq"] for key in doc["keyframes"]}
            extra = [{"seq": s, "time": round(s / m.fps, 6)} for s in sorted({0, m.n_frames - 1} - own)]
            doc["keyframes"] = sorted(doc["keyframes"] + extra, key=lambda key: key["seq"])
            doc["ends"] = True
        return doc
    joints = np.flatnonzero(~m.skeleton.end_site)
    keys = pick_keys(method, m, k, joints, ends=ends)
    doc = {
        "method": method,
        "file": file,
        "frames": m.n_frames,
        "fps": m.fps,
        "unit": m.unit,
        "k": int(len(keys)),
        "keyframes": [{"seq": int(i), "time": round(float(i / m.fps), 6)} for i in keys],
    }
    if ends:
        doc["ends"] = True
    return doc


def _thesis(features: str) -> Pick:
    def pick(motion: Motion, k: int, joints: NDArray, config) -> NDArray:
        from stream.selection.clustering import extract_keyframes

        return extract_keyframes(motion, k=k, features=features).indices

    return pick


register(Method("optimal", lambda m, k, j, c: optimal(m.positions[:, j], k), summary="the exact least-squares keys"))


def pick_keys(name: str, motion: Motion, k: int, joints: NDArray, config=None, ends: bool = False) -> NDArray:
    """Method ``name``'s sorted keys of ``motion``. With ``ends`` the first and last frame are among
    them, as an animation tool wants its keys: for ``optimal`` the exact k keys of least error that
    hold both ends (the optimum placed for the frames between); for any other method its keys and
    the two ends (uniform, greedy and minimax hold them already)."""
    if ends and name == "optimal":
        return optimal(motion.positions[:, joints], k, ends=True)
    keys = np.asarray(get(name).pick(motion, k, joints, config), dtype=np.intp)
    return with_ends(keys, motion.n_frames) if ends else keys


def with_ends(keys: NDArray, n_frames: int) -> NDArray:
    """``keys`` (sorted frame indices) and the first and last of ``n_frames`` frames."""
    return np.unique(np.r_[np.asarray(keys, dtype=np.intp), 0, n_frames - 1]) if n_frames else np.asarray(keys)


register(Method("uniform", lambda m, k, j, c: uniform(m.positions, k), summary="evenly spaced"))
register(Method("greedy", lambda m, k, j, c: greedy(m.positions[:, j], k), summary="Lim-Thalmann curve simplification"))
register(Method("minimax", lambda m, k, j, c: minimax(m.positions[:, j], k), summary="Salient-Poses-style minimax"))
register(Method("thesis-lri", _thesis("lri"), summary="the thesis pipeline on LRI features"))
register(Method("thesis-cartesian", _thesis("cartesian"), summary="the thesis pipeline on Cartesian positions"))
register(Method("error", lambda m, k, j, c: stream_keys(m, "error", c), live=True, summary="live, error selector"))
register(
    Method(
        "error-newest",
        lambda m, k, j, c: stream_keys(m, "error", c, "newest"),
        live=True,
        summary="live, error selector, the earlier commit rule",  # --commit newest
    )
)
register(Method("thesis", lambda m, k, j, c: stream_keys(m, "thesis", c), live=True, summary="live, thesis rule"))
