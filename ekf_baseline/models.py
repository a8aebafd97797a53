"""The EKF's motion and measurement models with their analytic Jacobians (seed's equations).

Pure functions of small arrays, so the tests can check every Jacobian against finite
differences. The robot block of the state is [x, y, theta, v, w].
"""
from __future__ import annotations

import math

import numpy as np


def odometry_motion(robot, distance: float, dheading: float):
    """Odometry as the control: move ``distance`` along the heading at the middle of the
    interval, turn by ``dheading``. Returns (new robot block, 5x5 Jacobian F)."""
    x, y, th, v, w = robot
    mid = th + 0.5 * dheading
    c, s = math.cos(mid), math.sin(mid)
    out = np.array([x + distance * c, y + distance * s, th + dheading, v, w])
    F = np.eye(5)
    F[0, 2] = -distance * s
    F[1, 2] = distance * c
    return out, F


def constant_velocity_motion(robot, dt: float):
    """The seed's differential-drive prediction from the state's own v and w (used when a
    source has no odometry, and to bring the pose to a range's time between odometry)."""
    x, y, th, v, w = robot
    c, s = math.cos(th), math.sin(th)
    out = np.array([x + v * c * dt, y + v * s * dt, th + w * dt, v, w])
    F = np.eye(5)
    F[0, 2] = -v * s * dt
    F[1, 2] = v * c * dt
    F[0, 3] = c * dt
    F[1, 3] = s * dt
    F[2, 4] = dt
    return out, F


def range_model(robot_xy, anchor_xy, scale: float = 1.0, offset: float = 0.0, floor: float = 1e-6):
    """Predicted range z = scale * |robot - anchor| + offset and its Jacobian, as
    (h, dh/drobot_xy (2,), dh/danchor_xy (2,), dh/d[scale, offset] (2,)).

    The distance in the denominator is floored so that a range taken at the anchor itself
    gives a zero (not NaN) Jacobian: ranges carry no direction there (seed failure 2).
    """
    dx = robot_xy[0] - anchor_xy[0]
    dy = robot_xy[1] - anchor_xy[1]
    d = math.hypot(dx, dy)
    df = max(d, floor)
    u = np.array([dx / df, dy / df])
    return scale * d + offset, scale * u, -scale * u, np.array([d, 1.0])
