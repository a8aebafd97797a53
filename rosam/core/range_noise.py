"""Range noise taken from the data, for a ranger that states no sigma (both estimators).

A range's innovation (the range minus the one predicted before it) has variance H P H^T + R.
Its spread, measured robustly (the MAD about zero: blind to the outliers a gate is there
for, up to half of them), minus the state's part H P H^T leaves R. An estimator whose H P H^T
is not honest passes 0 for it and gets the innovations' own scale: an upper bound of R, off by
the state's real share (the smoother: see rosam/smoother/anchors.py).

Never NaN: a non-finite innovation is not taken, and the estimate is clipped to [lo, hi]
(a floor, so quantised or repeated ranges, whose MAD can be 0, never make R over-sure).
"""
from __future__ import annotations

import math
import numpy as np

MAD_TO_SIGMA = 1.4826
MIN_SAMPLES = 30  # innovations before the estimate replaces the configured sigma


class AdaptiveRangeSigma:
    """``sigma``: the prior, the value until ``MIN_SAMPLES`` innovations are in; then the
    robust scale of the latest ``window``, recomputed every ``every`` innovations."""

    def __init__(self, sigma: float, window: int, lo: float, hi: float, enabled: bool = True, every: int = 1):
        self.sigma = sigma
        self.lo, self.hi = lo, hi
        self.enabled = enabled
        self.every = max(1, int(every))
        self.samples = 0  # innovations taken so far
        # a ring of (|y|, HPHt): the medians read it in place, no list of tuples converted
        self._ring = np.zeros((max(window, MIN_SAMPLES), 2))

    @property
    def estimated(self) -> bool:
        """Whether ``sigma`` is the data's by now (else still the prior)."""
        return self.enabled and self.samples >= MIN_SAMPLES

    def add(self, y: float, HPHt: float = 0.0) -> None:
        """One innovation and the state's part of its variance."""
        if not self.enabled or not (math.isfinite(y) and math.isfinite(HPHt)):
            return
        ring = self._ring
        ring[self.samples % len(ring)] = (abs(y), HPHt)
        self.samples += 1
        if self.samples < MIN_SAMPLES or self.samples % self.every:
            return
        a = ring[: min(self.samples, len(ring))]
        var = (MAD_TO_SIGMA * np.median(a[:, 0])) ** 2 - np.median(a[:, 1])
        self.sigma = min(max(math.sqrt(max(var, 0.0)), self.lo), self.hi)
