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

    def step_cov(self, distance: float, dheading: float) -> np.ndarray:
        d, h = abs(distance), abs(dheading)
        vxy = self.qxy * d + self.floor2
        vth = self.qtm * d + self.qtr * h + self.floor2
        return np.array([[vxy, 0.0, 0.0], [0.0, vxy, 0.0], [0.0, 0.0, vth]])


class Increment:
    """Relative pose from a keyframe to now, with its covariance, built step by step."""

    __slots__ = ("pose", "cov", "distance")

    def __init__(self):
        self.pose = np.zeros(3)
        self.cov = np.zeros((3, 3))
        self.distance = 0.0

    def add(self, step, step_cov: np.ndarray) -> None:
        """Compose one step (x, y, theta): se2.adjoint_inverse and se2.compose written out,
        the same arithmetic, without their calls (this runs after every odometry event)."""
        x, y, th = step
        c, s = math.cos(th), math.sin(th)
        # T = A * B: Sigma_T = Ad(B^-1) Sigma_A Ad(B^-1)^T + Sigma_B (right perturbations).
        J = np.array([[c, s, s * x - c * y], [-s, c, c * x + s * y], [0.0, 0.0, 1.0]])
        self.cov = J @ self.cov @ J.T + step_cov
        px, py, pth = self.pose.tolist()  # floats: unpacking an ndarray costs more than the maths
        ca, sa = math.cos(pth), math.sin(pth)
        self.pose = np.array([px + ca * x - sa * y, py + sa * x + ca * y, (pth + th + math.pi) % (2.0 * math.pi) - math.pi])
        self.distance += math.hypot(x, y)

    def copy(self) -> "Increment":
        c = Increment()
        c.pose, c.cov, c.distance = self.pose.copy(), self.cov.copy(), self.distance
        return c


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
