"""``AdaptiveRangeSigma`` with its two window medians kept sorted as the window slides.

The EKF re-estimates R after every range (``every=1``): two ``np.median`` calls over the
200-innovation window each time were 0.23 ms a range, as much as the Kalman update itself at
64 anchors. Here each window is a sorted list, updated by one insertion and one deletion per
innovation (bisect), and the median read off its middle: the same numbers to the bit (for an
even count ``np.median`` is the mean of the two middle values, ``(a + b) / 2``, computed here
the same way).
"""
from __future__ import annotations

import math
from bisect import bisect_left, insort

from rosam.core.range_noise import MAD_TO_SIGMA, MIN_SAMPLES, AdaptiveRangeSigma


def _median(s: list[float]) -> float:
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2.0


class RunningRangeSigma(AdaptiveRangeSigma):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._sorted: tuple[list[float], list[float]] = ([], [])

    def add(self, y: float, HPHt: float = 0.0) -> None:
        if not self.enabled or not (math.isfinite(y) and math.isfinite(HPHt)):
            return
        ring = self._ring
        slot = self.samples % len(ring)
        new = (abs(y), HPHt)
        full = self.samples >= len(ring)
        for k, s in enumerate(self._sorted):
            if full:  # the oldest innovation leaves the window
                del s[bisect_left(s, float(ring[slot, k]))]
            insort(s, float(new[k]))
        ring[slot] = new
        self.samples += 1
        if self.samples < MIN_SAMPLES or self.samples % self.every:
            return
        var = (MAD_TO_SIGMA * _median(self._sorted[0])) ** 2 - _median(self._sorted[1])
        self.sigma = min(max(math.sqrt(max(var, 0.0)), self.lo), self.hi)
