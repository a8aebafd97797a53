"""Planar motion in numpy: odometry steps as relative poses with covariance, composed between
keyframes. Pure numpy (called after every odometry event, so no gtsam object churn).

Poses are (x, y, theta); covariances are in gtsam's Pose2 tangent convention (vx, vy, omega
in the body frame, right perturbation), so they go straight into a BetweenFactorPose2.
"""
from __future__ import annotations

import math

import numpy as np


def compose(a, b) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    th = a[2] + b[2]
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
                     (th + math.pi) % (2.0 * math.pi) - math.pi])


def between(a, b) -> np.ndarray:
    """a^-1 * b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    th = b[2] - a[2]
    return np.array([c * dx + s * dy, -s * dx + c * dy, (th + math.pi) % (2.0 * math.pi) - math.pi])


def inverse(a) -> np.ndarray:
    return between(a, np.zeros(3))


def adjoint(p) -> np.ndarray:
    """Pose2 adjoint map in gtsam's tangent order (vx, vy, omega)."""
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([[c, -s, p[1]], [s, c, -p[0]], [0.0, 0.0, 1.0]])


def adjoint_inverse(p) -> np.ndarray:
    """adjoint(inverse(p)) in one go (runs after every odometry event)."""
    c, s = math.cos(p[2]), math.sin(p[2])
    x, y = p[0], p[1]
    # inverse(p) = (-c x - s y, s x - c y, -theta)
    return np.array([[c, s, s * x - c * y], [-s, c, c * x + s * y], [0.0, 0.0, 1.0]])


def odometry_step(distance: float, dheading: float) -> np.ndarray:
    """The relative pose of one odometry increment (heading at mid-interval, like
    rosam.deadreckoning.integrate_odometry)."""
    mid = 0.5 * dheading
    return np.array([distance * math.cos(mid), distance * math.sin(mid), dheading])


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
        return np.diag([vxy, vxy, vth])


class Increment:
    """Relative pose from a keyframe to now, with its covariance, built step by step."""

    __slots__ = ("pose", "cov", "distance")

    def __init__(self):
        self.pose = np.zeros(3)
        self.cov = np.zeros((3, 3))
        self.distance = 0.0

    def add(self, step: np.ndarray, step_cov: np.ndarray) -> None:
        # T = A * B: Sigma_T = Ad(B^-1) Sigma_A Ad(B^-1)^T + Sigma_B (right perturbations).
        J = adjoint_inverse(step)
        self.cov = J @ self.cov @ J.T + step_cov
        self.pose = compose(self.pose, step)
        self.distance += math.hypot(step[0], step[1])

    def copy(self) -> "Increment":
        c = Increment()
        c.pose, c.cov, c.distance = self.pose.copy(), self.cov.copy(), self.distance
        return c


def interpolate_relative(inc_pose: np.ndarray, distance: float, dheading: float, fraction: float) -> np.ndarray:
    """The relative pose a fraction of the way through the next odometry step (constant
    velocity over the step)."""
    f = min(max(fraction, 0.0), 1.0)
    return compose(inc_pose, odometry_step(f * distance, f * dheading))


def compose_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a_i * b_i for (N, 3) arrays."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1],
                            (a[:, 2] + b[:, 2] + np.pi) % (2.0 * np.pi) - np.pi])


def between_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a_i^-1 * b_i for (N, 3) arrays."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy,
                            (b[:, 2] - a[:, 2] + np.pi) % (2.0 * np.pi) - np.pi])
