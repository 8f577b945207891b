"""The live processor's hyperparameters: one frozen value, the single source of every default
(the CLI reads its flags' defaults from here)."""

from __future__ import annotations

from dataclasses import dataclass

from stream.live.selector import LIVE_SELECTORS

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
    below; its work falls with the square of that stride). Keys are emitted at
    most ``max_latency`` after they happen.
    ``persist`` is the thesis selector's.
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
    max_span: float = 2.0
    key_rate: float = 30.0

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

    def frames(self, fps: float) -> tuple[int, int, int]:
        """(refit_every, warmup, max_latency) in frames at ``fps``."""
        refit_every = max(int(round(self.refit * fps)), 1)
        warmup = max(int(round(self.warmup * fps)), self.k, 2)
        latency = max(int(round(self.max_latency * fps)), self.persist + 1)
        return refit_every, warmup, latency
