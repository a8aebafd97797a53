"""The range calibration (scale s, offset b) as the window holds it: first as one joint
(s, b) variable under the calibrated Python range factor, then, once the scale has settled,
as gtsam's native bias range factor on z / s with the scale held outside the graph.
"""
from __future__ import annotations

import gtsam
import numpy as np

from . import factors as F
from .graph import B

UNIT = np.array([1.0, 0.0])  # the calibration's prior mean


class JointCalibration:
    """The calibration as one (scale, offset) variable C in the graph, ranges as the
    calibrated CustomFactor (a Python callback per linearisation): the exact joint model,
    used while the scale is still moving along the scale-geometry valley."""

    native = False

    def __init__(self, anchors, ranges):
        self.anchors, self.ranges = anchors, ranges

    def key(self, ck):
        return ck

    def value(self, ck):
        return self.anchors.calib[ck]

    def prior(self, ck, mean, cov):
        return F.calib_prior(ck, mean, cov)

    def factor(self, rec):
        return self.ranges.calibrated(rec)

    def marginal(self, isam, ck):
        return isam.marginalCovariance(ck)

    def read(self, isam, ck):
        return np.asarray(isam.calculateEstimateVector(ck), dtype=float)


class NativeCalibration(JointCalibration):
    """The offset as the variable b' = b / s of gtsam's native bias range factor on z / s, the
    scale held outside the graph (scale.py): no Python on the hot path."""

    native = True

    def key(self, ck):
        return B(ck)

    def value(self, ck):
        c = self.anchors.calib[ck]
        return float(c[1] / c[0])

    def prior(self, ck, mean, cov):
        s = float(self.anchors.calib[ck][0])
        return gtsam.PriorFactorDouble(B(ck), float(mean[1]) / s,
                                       gtsam.noiseModel.Isotropic.Sigma(1, max(float(cov[1, 1]), 1e-18) ** 0.5 / s))

    def factor(self, rec):
        return self.ranges.factor(rec)

    def read(self, isam, ck):
        c = self.anchors.calib[ck]
        return np.array([c[0], isam.calculateEstimateDouble(B(ck)) * c[0]])

    def marginal(self, isam, ck):
        c = self.anchors.calib[ck]
        old = self.anchors.calib_cov.get(ck, self.anchors.calib_prior_cov())
        return np.diag([old[0, 0], float(isam.marginalCovariance(B(ck))[0, 0]) * c[0] ** 2])
