"""The graph's contents kept as plain records, turned into gtsam factors on demand.

Every factor the smoother adds is also kept here as a small record (not a gtsam object), so
the window can be rebuilt after a solver failure and the final refinement can solve the
whole log in one batch. Key naming: x<i> keyframe poses, l<j> anchors, c<j> calibration
(c0 global; c<j+1> per anchor).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np

from . import factors as F


# gtsam.Symbol layout (char in the top byte, index below), computed here without a call
# into the bindings: these run several times per event.
def X(i: int) -> int:
    return (ord("x") << 56) | i


def L(j: int) -> int:
    return (ord("l") << 56) | j


def C(j: int) -> int:
    return (ord("c") << 56) | j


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
                        max_iterations: int = 100, deadline: float | None = None) -> gtsam.Values:
    """Batch LM. With ``deadline`` (a time.monotonic() instant) the iterations are driven
    from here and stop at it, returning the values reached so far: LM never increases the
    error, so an early stop is never worse than ``initial``. (gtsam's optimize() has no
    wall-time limit; from a bad start on a long log one iteration can take seconds.)"""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-6)
    params.setAbsoluteErrorTol(1e-6)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    if deadline is None:
        return opt.optimize()
    prev = opt.error()
    upper = params.getlambdaUpperBound()
    while opt.iterations() < max_iterations and time.monotonic() < deadline:
        opt.iterate()
        cur = opt.error()
        if gtsam.checkConvergence(params, prev, cur) or opt.lambda_() >= upper:
            break
        prev = cur
    return opt.values()
