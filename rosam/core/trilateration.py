"""Where the robot starts, from its first ranges to known anchors, when no start pose is given.

A live UWB user switches the tag on somewhere among surveyed anchors: the position is then
observable from ranges alone (three or more anchors not on one line), the heading is not
until the robot moves (``rosam.core.heading``). ``StartFinder`` collects the first ranges (the
robot assumed still, or slow, over a short window) and fixes the position with the shared
robust multilateration (``rosam.core.multilateration``: the anchors are the known points, the
robot the unknown one), saying how sure it is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .events import RangeEvent
from .multilateration import multilaterate

# Cost gap (chi-square units) the fix must win by over its mirror image across the anchors'
# main axis: anchors nearly on one line leave two positions that fit equally well.
START_AMBIGUITY = 9.0


@dataclass
class StartFix:
    xy: np.ndarray  # (2,)
    cov: np.ndarray  # (2, 2)
    rms_residual_m: float
    n_anchors: int


def fix_position(anchor_xy, ranges, range_sigma: float = 0.1) -> StartFix | None:
    """The robot position from one range per known anchor, or None when the anchors do not
    fix a point (fewer than three distinct, all on one line, or an ambiguous mirror)."""
    a = np.asarray(anchor_xy, dtype=float).reshape(-1, 2)
    fit = multilaterate(a, ranges, sigma_floor=range_sigma, min_points=3)
    if fit is None or fit.runner_up_gap < START_AMBIGUITY:
        return None
    sigma = max(range_sigma, fit.rms)
    return StartFix(fit.xy, fit.cov * (sigma / fit.sigma) ** 2, fit.rms, len(a))


class StartFinder:
    """Collects ranges to known anchors until a start position can be fixed.

    ``window_s``: only the ranges of the last seconds count (the robot may already move);
    ``min_anchors``: distinct anchors needed; ``range_sigma``: assumed range noise (m), the
    floor of the reported uncertainty.
    """

    def __init__(self, anchors: dict[str, tuple[float, float]], window_s: float = 2.0, min_anchors: int = 3,
                 range_sigma: float = 0.1):
        self.anchors = {str(k): (float(v[0]), float(v[1])) for k, v in anchors.items()}
        self.window_s = window_s
        self.min_anchors = min_anchors
        self.range_sigma = range_sigma
        self._buf: list[RangeEvent] = []

    @property
    def possible(self) -> bool:
        return len(self.anchors) >= self.min_anchors

    def add(self, ev: RangeEvent, fit: bool = True) -> StartFix | None:
        """Take one range; returns a fix as soon as one is possible, else None. ``fit=False``
        keeps the range without fitting (the fit is the cost: with 64 anchors, 18 ms)."""
        if ev.anchor not in self.anchors or not (math.isfinite(ev.range) and ev.range >= 0):
            return None
        self._buf.append(ev)
        self._buf = [e for e in self._buf if ev.t - e.t <= self.window_s]
        if not fit:
            return None
        latest: dict[str, list[float]] = {}
        for e in self._buf:
            latest.setdefault(e.anchor, []).append(e.range)
        if len(latest) < self.min_anchors:
            return None
        ids = sorted(latest)
        # The median per anchor: one multipath outlier must not place the start.
        return fix_position(np.array([self.anchors[i] for i in ids]), np.array([np.median(latest[i]) for i in ids]),
                            self.range_sigma)
