"""Range noise R taken from the data: the filter runs on a ranger of unknown noise.

The innovation of a range has variance H P H^T + R; its spread, measured robustly (the MAD,
blind to the outliers the gate is there for), minus the predicted part H P H^T leaves R.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

MAD_TO_SIGMA = 1.4826
MIN_SAMPLES = 30  # innovations before the estimate replaces the configured sigma


class AdaptiveRangeSigma:
    def __init__(self, sigma: float, window: int, lo: float, hi: float, enabled: bool = True):
        self.sigma = sigma
        self.lo, self.hi = lo, hi
        self.enabled = enabled
        self._innovations: deque = deque(maxlen=max(window, MIN_SAMPLES))

    def add(self, y: float, HPHt: float) -> None:
        """One innovation and the state's part of its variance."""
        if not self.enabled:
            return
        self._innovations.append((abs(y), HPHt))
        if len(self._innovations) < MIN_SAMPLES:
            return
        a = np.asarray(self._innovations)
        var = (MAD_TO_SIGMA * np.median(a[:, 0])) ** 2 - np.median(a[:, 1])
        self.sigma = min(max(math.sqrt(max(var, 0.0)), self.lo), self.hi)
