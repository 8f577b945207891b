"""The live processor's hyperparameters: one frozen value, the single source of every default
(the CLI reads its flags' defaults from here)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from stream.live.selector import LIVE_SELECTORS, LatencyError, SelectorKind, SelectorParams

__all__ = ["CLI_DEFAULTS", "ProcessorConfig"]


@dataclass(frozen=True)
class ProcessorConfig:
    """Hyperparameters. Times are in seconds of stream time and become frame
    counts at the stream's own rate.

    ``k`` clusters; ``refit`` seconds between model updates (the B of the
    design: 240 frames at 120 Hz); ``warmup`` seconds before the first fit
    (at least ``k`` frames); ``max_components`` the IncrementalPCA size (the
    dimension used is at most this); ``max_latency`` seconds from a keyframe
    to its event; ``seed`` for MiniBatchKMeans. ``fit_rate``: the partial fits see at most this many frames
    per second of stream (every fourth frame at 120 Hz, all at 30 Hz):
    neighbouring frames at 120 Hz are near duplicates, and the fits are the
    processor's main cost (an SVD of 145 x 159 takes 2.7 ms here); the
    running statistics still take every frame.

    ``selector``: a name in :data:`~stream.live.selector.LIVE_SELECTORS`, ``"error"`` (the default)
    or ``"thesis"``; ``params`` its parameters (:class:`~stream.live.selector.ErrorParams`,
    :class:`~stream.live.selector.ThesisParams`; None: the selector's defaults, which
    :attr:`selector_params` gives either way). Keys are emitted at most ``max_latency`` after they
    happen (in whole frames: ``floor(max_latency x fps)``).

    ``handover``: seconds of stream from a refit to the frame its model takes effect at (the
    fit runs meanwhile, off the frame path when the processor has a worker: see
    :mod:`stream.live.processor`); at most one frame less than ``refit``.

    ``candidates``: also announce provisional keys, ``candidate_delay`` seconds after they
    first appear on the selector's path, and confirm or retract each
    (:mod:`stream.live.candidates`); the committed keys are the same either way.
    """

    k: int = 8
    refit: float = 2.0
    fit_rate: float = 30.0
    warmup: float = 0.5
    max_components: int = 24
    variance: float = 0.95
    max_latency: float = 1.0
    seed: int = 0
    selector: str = "error"
    params: SelectorParams | None = None
    candidates: bool = False
    candidate_delay: float = 0.025
    handover: float = 0.25

    def __post_init__(self) -> None:
        if self.selector not in LIVE_SELECTORS:
            raise ValueError(f"unknown selector {self.selector!r}; expected one of {', '.join(LIVE_SELECTORS)}")
        kind = LIVE_SELECTORS[self.selector]
        if self.params is not None and not isinstance(self.params, kind.Params):
            wanted, given = kind.Params.__name__, type(self.params).__name__
            raise ValueError(f"the {self.selector} selector takes {wanted}, not {given}")
        self.selector_params.check(self.max_latency)
        if self.k < 1 or self.max_components < 1:
            raise ValueError("k and max_components must be positive")
        if not (self.refit > 0 and self.warmup > 0 and self.max_latency > 0 and self.fit_rate > 0):
            raise ValueError("refit, warmup, max_latency and fit_rate must be positive")
        if not 0 < self.variance <= 1:
            raise ValueError("variance must be in (0, 1]")
        if not (self.candidate_delay >= 0 and self.handover >= 0):
            raise ValueError("candidate_delay and handover must be >= 0")

    def with_selector(self, selector: str, params: SelectorParams | None = None) -> ProcessorConfig:
        """This config with another selector: ``params``, or these if they are that selector's, or its defaults."""
        if params is None and isinstance(self.params, LIVE_SELECTORS[selector].Params):
            params = self.params
        return replace(self, selector=selector, params=params)

    @property
    def kind(self) -> SelectorKind:
        """The selector's class in :data:`~stream.live.selector.LIVE_SELECTORS`."""
        return LIVE_SELECTORS[self.selector]

    @property
    def selector_params(self) -> SelectorParams:
        """``params``, or the selector's defaults."""
        return self.kind.Params() if self.params is None else self.params

    def frames(self, fps: float) -> tuple[int, int, int]:
        """(refit_every, warmup, max_latency) in frames at ``fps``. A selector that takes labelled
        frames (the thesis rule) has its first model fitted in time for the bound.
        :class:`~stream.live.selector.LatencyError` if the bound is shorter than the
        selector can keep at this rate (its ``least_latency``)."""
        refit_every = max(int(round(self.refit * fps)), 1)
        warmup = max(int(round(self.warmup * fps)), self.k, 2)
        latency = int(self.max_latency * fps + 1e-9)
        least = self.kind.least_latency(self.selector_params, fps, self.k)
        if latency < least:
            seconds = math.ceil(least / fps * 1000) / 1000  # rounded up: that bound is kept
            raise LatencyError(
                f"--max-latency {self.max_latency:g} s is shorter than the {self.selector} selector can keep at "
                f"{fps:g} Hz: the least is {seconds:g} s ({least} frame{'s' * (least > 1)})"
            )
        if self.kind.labelled:
            warmup = max(min(warmup, latency + 1), self.k, 2)
        return refit_every, warmup, latency


#: The defaults of the command line (``kfm monitor``, ``kfm demo``): these, but candidates announced
#: (a tool listening live wants the keys early; a library caller asks for them). Every processor
#: flag's default is this config's (tests/test_cli.py checks it), so a default has one home.
CLI_DEFAULTS = ProcessorConfig(candidates=True)
