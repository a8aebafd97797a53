"""The odometry's noise taken from the data: a variance factor on its model (or on its stated
covariance), learnt from the ranges' innovations (math only).

A default odometry model is a guess: 10x too pessimistic, it lets every range pull the track
off odometry that is better than the ranges. A range's innovation has variance S, of which
f b is the odometry noise's part (f the factor, b the sensitivity of S to it, carried by the
estimator through its updates as d P / d f) and the rest is the ranges', the anchors' and what
was known before. The share g = f b / S is how far the range can teach f: dense ranges have a
small share and leave f to the ranges that follow odometry-only stretches.

Each range moves log f by one robust scoring step: the sign of its NIS against the
chi-square's median (half of an honest filter's NIS lie above it; the sign is blind to the
size of a multipath range, where a clipped NIS still pushed f up), weighted by g, over the
information so far (g^2, forgotten over ``window`` ranges) plus a prior weight in fully
informative ranges. Bounded to [lo, hi].
"""
from __future__ import annotations

import math

CHI2_1_MEDIAN = 0.454936  # the median of a chi-square with 1 dof
# d P(NIS > median) / d log f at an honest S is 0.43: its inverse makes the sign a Newton step
SIGN_GAIN = 2.3


class NoiseScale:
    """``factor``: the variance factor on the odometry's noise, in [lo, hi]; 1 until data move it."""

    def __init__(self, lo: float, hi: float, prior_weight: float, window: int, enabled: bool = True):
        self.bounds = (math.log(lo), math.log(hi))
        self.prior = max(float(prior_weight), 1e-9)
        self.keep = 1.0 - 1.0 / max(int(window), 1)
        self.enabled = enabled and lo < hi
        self.log_f = 0.0
        self.info = 0.0  # the data's information so far (forgotten over the window)
        self.samples = 0

    @property
    def factor(self) -> float:
        return math.exp(self.log_f)

    def add(self, nis: float, share: float) -> None:
        """One range: its NIS and the odometry noise's share f b / S of its innovation variance."""
        if not self.enabled or not (math.isfinite(nis) and math.isfinite(share)) or share <= 0.0:
            return
        g = min(share, 1.0)
        self.info = self.keep * self.info + g * g
        step = SIGN_GAIN * g * (1.0 if nis > CHI2_1_MEDIAN else -1.0) / (self.info + self.prior)
        lo, hi = self.bounds
        self.log_f = min(max(self.log_f + step, lo), hi)
        self.samples += 1
