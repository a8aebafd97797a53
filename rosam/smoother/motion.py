"""Planar motion in numpy: odometry steps as relative poses with covariance, composed between
keyframes. Pure numpy (called after every odometry event, so no gtsam object churn).

Poses are (x, y, theta); covariances are in gtsam's Pose2 tangent convention (vx, vy, omega
in the body frame, right perturbation), so they go straight into a BetweenFactorPose2.
"""
from __future__ import annotations

import math

import numpy as np

from rosam.core.se2 import adjoint, adjoint_inverse, between, between_many, compose, compose_many, inverse  # noqa: F401


class MotionNoise:
    """Variance that grows with the motion: a random walk per metre driven and per radian
    turned, so composing N small steps gives the same noise as one big one (keyframe
    decimation does not change the model)."""

    def __init__(self, sigma_xy_per_sqrt_m: float, sigma_theta_per_sqrt_m: float,
                 sigma_theta_per_sqrt_rad: float, floor: float):
        self.qxy = sigma_xy_per_sqrt_m ** 2
        self.qtm = sigma_theta_per_sqrt_m ** 2
        self.qtr = sigma_theta_per_sqrt_rad ** 2
        self.floor2 = floor ** 2

    def step_cov(self, distance: float, dheading: float) -> tuple[float, float, float]:
        """The step's variances (x, y, theta), a diagonal covariance."""
        d, h = abs(distance), abs(dheading)
        vxy = self.qxy * d + self.floor2
        return vxy, vxy, self.qtm * d + self.qtr * h + self.floor2


class Increment:
    """Relative pose from a keyframe to now, with its covariance, built step by step. Kept as
    floats (the covariance as its upper triangle): this runs after every odometry event, where
    3x3 numpy products cost more than their arithmetic. ``xyt`` is the pose as a tuple; ``pose``
    and ``cov`` give arrays."""

    __slots__ = ("xyt", "_c", "distance")

    def __init__(self):
        self.xyt = (0.0, 0.0, 0.0)
        self._c = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # c00 c01 c02 c11 c12 c22
        self.distance = 0.0

    @property
    def pose(self) -> np.ndarray:
        return np.array(self.xyt)

    @pose.setter
    def pose(self, p) -> None:
        self.xyt = (float(p[0]), float(p[1]), float(p[2]))

    @property
    def cov(self) -> np.ndarray:
        return full(self._c)

    @cov.setter
    def cov(self, m) -> None:
        self._c = upper(m)

    @property
    def c6(self) -> tuple:
        """The covariance's upper triangle (c00 c01 c02 c11 c12 c22) as floats."""
        return self._c

    def var_xy(self) -> float:
        """Half the position variance's trace: the isotropic share a range adds to its sigma."""
        return 0.5 * (self._c[0] + self._c[3])

    def add(self, step, step_cov) -> None:
        """Compose one step (x, y, theta) with its covariance (3x3, or the three variances of a
        diagonal one): se2.compose and Ad(B^-1) Sigma_A Ad(B^-1)^T + Sigma_B (right
        perturbations) written out."""
        x, y, th = step
        n00, n01, n02, n11, n12, n22 = carried(self._c, step)
        if type(step_cov) is tuple:
            q00, q11, q22 = step_cov
            self._c = (n00 + q00, n01, n02, n11 + q11, n12, n22 + q22)
        else:
            q = step_cov
            self._c = (n00 + q[0][0], n01 + q[0][1], n02 + q[0][2], n11 + q[1][1], n12 + q[1][2], n22 + q[2][2])
        px, py, pth = self.xyt
        ca, sa = math.cos(pth), math.sin(pth)
        self.xyt = (px + ca * x - sa * y, py + sa * x + ca * y, (pth + th + math.pi) % (2.0 * math.pi) - math.pi)
        self.distance += math.hypot(x, y)

    def copy(self) -> "Increment":
        c = Increment()
        c.xyt, c._c, c.distance = self.xyt, self._c, self.distance
        return c


def upper(m) -> tuple:
    """A symmetric 3x3's upper triangle (c00 c01 c02 c11 c12 c22) as floats."""
    (a, b, c), (_, d, e), (_, _, f) = np.asarray(m, dtype=float).tolist()
    return a, b, c, d, e, f


def full(c6) -> np.ndarray:
    """The symmetric 3x3 of an upper triangle (c00 c01 c02 c11 c12 c22)."""
    a, b, c, d, e, f = c6
    return np.array([[a, b, c], [b, d, e], [c, e, f]])


def carried(S, step) -> tuple:
    """Ad(B^-1) Sigma Ad(B^-1)^T for B = step (x, y, theta), Sigma as its upper triangle
    (c00 c01 c02 c11 c12 c22), written out in floats: the covariance of a pose carried
    forward by a relative motion (right perturbations)."""
    x, y, th = step
    c, s = math.cos(th), math.sin(th)
    u, v = s * x - c * y, c * x + s * y  # J = [[c, s, u], [-s, c, v], [0, 0, 1]]
    S00, S01, S02, S11, S12, S22 = S
    m00, m01, m02 = c * S00 + s * S01 + u * S02, c * S01 + s * S11 + u * S12, c * S02 + s * S12 + u * S22
    m10, m11, m12 = -s * S00 + c * S01 + v * S02, -s * S01 + c * S11 + v * S12, -s * S02 + c * S12 + v * S22
    n00, n01, n11 = m00 * c + m01 * s + m02 * u, -m00 * s + m01 * c + m02 * v, -m10 * s + m11 * c + m12 * v
    return n00, n01, m02, n11, m12, S22


def interpolate_step(step, fraction: float) -> np.ndarray:
    """The relative pose a fraction of the way through one odometry increment (dx, dy,
    dtheta): constant curvature and a constant slip angle over the step, so a unicycle's
    step (chord at half its turn) gives the chord of the partial arc, f * d at f * dtheta / 2,
    and lateral motion keeps its share."""
    f = min(max(fraction, 0.0), 1.0)
    dx, dy, dth = step
    length = math.hypot(dx, dy)
    psi = math.atan2(dy, dx) - (1.0 - f) * 0.5 * dth
    return np.array([f * length * math.cos(psi), f * length * math.sin(psi), f * dth])
