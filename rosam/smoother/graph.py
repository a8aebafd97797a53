"""The graph's contents kept as plain records, turned into gtsam factors on demand.

Every factor the smoother adds is also kept here as a small record (not a gtsam object), so
the window can be rebuilt after a solver failure and the final refinement can solve the
whole log in one batch. Key naming: x<i> keyframe poses, l<j> anchors, c<j> calibration
(c0 global; c<j+1> per anchor).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from . import factors as F


def X(i: int) -> int:
    return gtsam.symbol("x", i)


def L(j: int) -> int:
    return gtsam.symbol("l", j)


def C(j: int) -> int:
    return gtsam.symbol("c", j)


@dataclass(slots=True)
class BetweenRecord:
    i: int
    j: int
    rel: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3)


@dataclass(slots=True)
class RangeRecord:
    k: int  # keyframe the range hangs on
    anchor: str
    offset: np.ndarray  # (2,) sensor position in keyframe k's frame at the range's time
    z: float
    sigma: float  # effective sigma (measurement + offset uncertainty)
    t: float


class NoiseCache:
    """Robust range noise models, shared between factors of (nearly) equal sigma."""

    def __init__(self, kernel: str, k: float):
        self.kernel, self.k = kernel, k
        self._cache: dict[int, object] = {}

    def __call__(self, sigma: float):
        key = int(round(sigma * 1000.0))
        m = self._cache.get(key)
        if m is None:
            m = self._cache[key] = F.range_noise(max(key, 1) / 1000.0, self.kernel, self.k)
        return m


def range_factor(rec: RangeRecord, anchor_index: int, calib_key: int, noise: NoiseCache):
    return F.calibrated_range_factor(X(rec.k), L(anchor_index), calib_key, rec.offset, rec.z,
                                     noise(rec.sigma))


def between(rec: BetweenRecord):
    return F.between_factor(X(rec.i), X(rec.j), rec.rel, rec.cov)


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                        max_iterations: int = 100) -> gtsam.Values:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-6)
    params.setAbsoluteErrorTol(1e-6)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()


def finite_values(values: gtsam.Values) -> bool:
    """True when no value of a solve is NaN or inf (a failed solve must never be adopted)."""
    for k in values.keys():
        ch = gtsam.Symbol(k).chr()
        if ch == ord("x"):
            p = values.atPose2(k)
            v = (p.x(), p.y(), p.theta())
        elif ch == ord("l"):
            v = values.atPoint2(k)
        else:
            v = values.atVector(k)
        if not np.all(np.isfinite(v)):
            return False
    return True
