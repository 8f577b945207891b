"""The live processor's hyperparameters: one frozen value, the single source of every default
(the CLI reads its flags' defaults from here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from stream.live.keyer import COMMIT_RULES
from stream.live.selector import LIVE_SELECTORS, LatencyError, least_latency

__all__ = ["ProcessorConfig"]


@dataclass(frozen=True)
class ProcessorConfig:
    """Hyperparameters. Times are in seconds of stream time and become frame
    counts at the stream's own rate.

    ``k`` clusters; ``refit`` seconds between model updates (the B of the
    design: 240 frames at 120 Hz); ``warmup`` seconds before the first fit
    (at least ``k`` frames); ``max_components`` the IncrementalPCA size (the
    dimension used is at most this); ``persist`` frames a label change must
    hold; ``max_latency`` seconds from a keyframe to its event; ``seed`` for
    MiniBatchKMeans. ``fit_rate``: the partial fits see at most this many frames
    per second of stream (every fourth frame at 120 Hz, all at 30 Hz):
    neighbouring frames at 120 Hz are near duplicates, and the fits are the
    processor's main cost (an SVD of 145 x 159 takes 2.7 ms here); the
    running statistics still take every frame.

    ``selector``: a name in :data:`~stream.live.selector.LIVE_SELECTORS`, ``"error"`` or ``"thesis"``. For ``"error"``,
    ``key_error`` is the fraction of body height that prices a key and
    ``max_span`` the longest interval between two keys, in seconds;
    ``key_rate`` how many frames per second the keyer sees, as candidate keys
    and as samples of the error (every fourth frame at 120 Hz, all at 30 Hz and
    below; its work falls with the square of that stride); ``commit_rule`` which
    path's first key is committed (:data:`~stream.live.keyer.COMMIT_RULES`: ``"open"``,
    the default, charges a path ``open_rate`` keys per second since its last key;
    ``"newest"`` is the earlier rule). Keys are emitted at most ``max_latency`` after
    they happen (in whole frames: ``floor(max_latency x fps)``).
    ``persist`` is the thesis selector's.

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
    persist: int = 3
    max_latency: float = 1.0
    seed: int = 0
    selector: str = "error"
    key_error: float = 0.01
    max_span: float = 4.0
    key_rate: float = 30.0
    commit_rule: str = "open"
    open_rate: float = 1.0
    candidates: bool = False
    candidate_delay: float = 0.025
    handover: float = 0.25

    def __post_init__(self) -> None:
        if self.selector not in LIVE_SELECTORS:
            raise ValueError(f"unknown selector {self.selector!r}; expected one of {', '.join(LIVE_SELECTORS)}")
        if not (self.key_error > 0 and self.key_rate > 0 and self.max_span > self.max_latency):
            raise ValueError("key_error and key_rate must be positive and max_span longer than max_latency")
        if self.k < 1 or self.persist < 1 or self.max_components < 1:
            raise ValueError("k, persist and max_components must be positive")
        if not (self.refit > 0 and self.warmup > 0 and self.max_latency > 0 and self.fit_rate > 0):
            raise ValueError("refit, warmup, max_latency and fit_rate must be positive")
        if not 0 < self.variance <= 1:
            raise ValueError("variance must be in (0, 1]")
        if self.commit_rule not in COMMIT_RULES:
            raise ValueError(f"unknown commit rule {self.commit_rule!r}; expected one of {', '.join(COMMIT_RULES)}")
        if not (self.open_rate >= 0 and self.candidate_delay >= 0 and self.handover >= 0):
            raise ValueError("open_rate, candidate_delay and handover must be >= 0")

    def frames(self, fps: float) -> tuple[int, int, int]:
        """(refit_every, warmup, max_latency) in frames at ``fps``. The thesis rule labels
        every frame before it decides, so its first model is fitted in time for the bound.
        :class:`~stream.live.selector.LatencyError` if the bound is shorter than the
        selector can keep at this rate (:func:`~stream.live.selector.least_latency`)."""
        refit_every = max(int(round(self.refit * fps)), 1)
        warmup = max(int(round(self.warmup * fps)), self.k, 2)
        latency = int(self.max_latency * fps + 1e-9)
        least = least_latency(self.selector, fps, self)
        if latency < least:
            seconds = math.ceil(least / fps * 1000) / 1000  # rounded up: that bound is kept
            raise LatencyError(
                f"--max-latency {self.max_latency:g} s is shorter than the {self.selector} selector can keep at "
                f"{fps:g} Hz: the least is {seconds:g} s ({least} frame{'s' * (least > 1)})"
            )
        if self.selector == "thesis":
            warmup = max(min(warmup, latency + 1), self.k, 2)
        return refit_every, warmup, latency
