"""The live processor's settings: frozen values, nested by concern (the model, the selector by its
own parameters' type, the candidates), the single home of every default (the CLI reads its flags'
defaults from :data:`CLI_DEFAULTS`, and a test checks that)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from stream.live.selector import LIVE_SELECTORS, ErrorParams, LatencyError, SelectorKind, SelectorParams, params_of

__all__ = ["CLI_DEFAULTS", "CandidateConfig", "ModelConfig", "ProcessorConfig"]


@dataclass(frozen=True)
class ModelConfig:
    """The online model's hyperparameters. Times are in seconds of stream time and become frame
    counts at the stream's own rate.

    ``k`` clusters; ``refit`` seconds between model updates (the B of the design: 240 frames at
    120 Hz); ``warmup`` seconds before the first fit (at least ``k`` frames); ``max_components``
    the IncrementalPCA size (the dimension used is at most this), of which those keeping
    ``variance`` are used; ``seed`` for MiniBatchKMeans. ``fit_rate``: the partial fits see at
    most this many frames per second of stream (every fourth frame at 120 Hz, all at 30 Hz):
    neighbouring frames at 120 Hz are near duplicates, and the fits are the processor's main cost
    (an SVD of 145 x 159 takes 2.7 ms here); the running statistics still take every frame.
    ``handover``: seconds of stream from a refit to the frame its model takes effect at (the fit
    runs meanwhile, off the frame path when the processor has a worker: see
    :mod:`stream.live.processor`); at most one frame less than ``refit``."""

    k: int = 8
    refit: float = 2.0
    fit_rate: float = 30.0
    warmup: float = 0.5
    max_components: int = 24
    variance: float = 0.95
    seed: int = 0
    handover: float = 0.25

    def __post_init__(self) -> None:
        if self.k < 1 or self.max_components < 1:
            raise ValueError("k and max_components must be positive")
        if not (self.refit > 0 and self.warmup > 0 and self.fit_rate > 0):
            raise ValueError("refit, warmup and fit_rate must be positive")
        if not 0 < self.variance <= 1:
            raise ValueError("variance must be in (0, 1]")
        if not self.handover >= 0:
            raise ValueError("handover must be >= 0")


@dataclass(frozen=True)
class CandidateConfig:
    """Provisional keys announced ``delay`` seconds after they first appear on the selector's path,
    each then confirmed or retracted (:mod:`stream.live.candidates`)."""

    delay: float = 0.025

    def __post_init__(self) -> None:
        if not self.delay >= 0:
            raise ValueError("the candidates' delay must be >= 0")


@dataclass(frozen=True)
class ProcessorConfig:
    """A live processor's settings: the ``model``'s; the ``selector``, named by its parameters'
    type (:class:`~stream.live.selector.ErrorParams`, the default: least reconstruction error for
    the keys' number; :class:`~stream.live.selector.ThesisParams`: the thesis' rule made causal);
    ``candidates`` (None: none announced; the committed keys are the same either way); keys are
    emitted at most ``max_latency`` seconds after they happen (in whole frames:
    ``floor(max_latency x fps)``)."""

    model: ModelConfig = ModelConfig()
    selector: SelectorParams = ErrorParams()
    candidates: CandidateConfig | None = None
    max_latency: float = 1.0

    def __post_init__(self) -> None:
        known = tuple(kind.Params for kind in LIVE_SELECTORS.values())  # the registered selectors'
        if not isinstance(self.selector, known):
            names = " or ".join(k.__name__ for k in known)
            raise ValueError(f"selector: a selector's parameters ({names}), not {self.selector!r}")
        if not self.max_latency > 0:
            raise ValueError("max_latency must be positive")
        self.selector.check(self.max_latency)

    def with_selector(self, name: str) -> ProcessorConfig:
        """This config with the selector called ``name``: these parameters if they are its, or its
        defaults (ValueError for a name no selector has)."""
        defaults = params_of(name)
        return self if isinstance(self.selector, type(defaults)) else replace(self, selector=defaults)

    @property
    def kind(self) -> SelectorKind:
        """The selector's class in :data:`~stream.live.selector.LIVE_SELECTORS`."""
        return LIVE_SELECTORS[self.selector.name]

    def frames(self, fps: float) -> tuple[int, int, int]:
        """(refit_every, warmup, max_latency) in frames at ``fps``. A selector that takes labelled
        frames (the thesis rule) has its first model fitted in time for the bound.
        :class:`~stream.live.selector.LatencyError` if the bound is shorter than the
        selector can keep at this rate (its ``least_latency``)."""
        m = self.model
        refit_every = max(int(round(m.refit * fps)), 1)
        warmup = max(int(round(m.warmup * fps)), m.k, 2)
        latency = int(self.max_latency * fps + 1e-9)
        least = self.kind.least_latency(self.selector, fps, m.k)
        if latency < least:
            seconds = math.ceil(least / fps * 1000) / 1000  # rounded up: that bound is kept
            raise LatencyError(
                f"--max-latency {self.max_latency:g} s is shorter than the {self.selector.name} selector can keep at "
                f"{fps:g} Hz: the least is {seconds:g} s ({least} frame{'s' * (least > 1)})"
            )
        if self.kind.labelled:
            warmup = max(min(warmup, latency + 1), m.k, 2)
        return refit_every, warmup, latency


#: The defaults of the command line (``kfm monitor``, ``kfm demo``): these, but candidates announced
#: (a tool listening live wants the keys early; a library caller asks for them). Every processor
#: flag's default is this config's (tests/test_cli.py checks it), so a default has one home.
CLI_DEFAULTS = ProcessorConfig(candidates=CandidateConfig())
