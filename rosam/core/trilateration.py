"""Where the robot starts, from its first ranges to known anchors, when no start pose is given.

A live UWB user switches the tag on somewhere among surveyed anchors: the position is then
observable from ranges alone (three or more anchors not on one line), the heading is not
until the robot moves. ``StartFinder`` collects the first ranges (the robot assumed still,
or slow, over a short window), solves a least-squares trilateration, and says how sure it is;
estimators then start from that position with an uninformative heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .events import RangeEvent


@dataclass
class StartFix:
    xy: np.ndarray  # (2,)
    cov: np.ndarray  # (2, 2)
    rms_residual_m: float
    n_anchors: int


def trilaterate(anchor_xy: np.ndarray, ranges: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Gauss-Newton least squares for the point whose distances to ``anchor_xy`` (N, 2) are
    ``ranges`` (N,). Returns (xy, (J^T J)^-1, rms residual), or None when the geometry does not
    fix a point (fewer than three distinct anchors, or all on one line)."""
    a = np.asarray(anchor_xy, dtype=float).reshape(-1, 2)
    r = np.asarray(ranges, dtype=float).reshape(-1)
    if len(np.unique(a.round(6), axis=0)) < 3:
        return None
    # Closed-form start: differences of squared ranges are linear in the position.
    A = 2.0 * (a[1:] - a[0])
    b = (r[0] ** 2 - r[1:] ** 2) + np.sum(a[1:] ** 2, axis=1) - np.sum(a[0] ** 2)
    if np.linalg.matrix_rank(A) < 2:
        return None
    p = np.linalg.lstsq(A, b, rcond=None)[0]
    for _ in range(iterations):
        d = a - p
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        J = -d / dist[:, None]
        res = dist - r
        step = np.linalg.lstsq(J, -res, rcond=None)[0]
        p = p + step
        if np.linalg.norm(step) < 1e-9:
            break
    d = a - p
    dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    J = -d / dist[:, None]
    JtJ = J.T @ J
    if np.linalg.cond(JtJ) > 1e8:
        return None
    rms = float(np.sqrt(np.mean((dist - r) ** 2)))
    return p, np.linalg.inv(JtJ), rms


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

    def add(self, ev: RangeEvent) -> StartFix | None:
        """Take one range; returns a fix as soon as one is possible, else None."""
        if ev.anchor not in self.anchors or not (math.isfinite(ev.range) and ev.range >= 0):
            return None
        self._buf.append(ev)
        self._buf = [e for e in self._buf if ev.t - e.t <= self.window_s]
        latest: dict[str, list[float]] = {}
        for e in self._buf:
            latest.setdefault(e.anchor, []).append(e.range)
        if len(latest) < self.min_anchors:
            return None
        ids = sorted(latest)
        # The median per anchor: one multipath outlier must not place the start.
        sol = trilaterate(np.array([self.anchors[i] for i in ids]), np.array([np.median(latest[i]) for i in ids]))
        if sol is None:
            return None
        xy, inv_jtj, rms = sol
        sigma = max(self.range_sigma, rms)
        return StartFix(xy, inv_jtj * sigma ** 2, rms, len(ids))
