"""Factors of the range-only graph: a range with self-calibration, odometry, priors.

The range factor: z = s * |t_k + R_k d - a| + b, on keyframe pose k (Pose2), anchor a
(Point2) and calibration c = (s, b) (a 2-vector), where d is the sensor's offset from the
keyframe (the partial odometry composed from the keyframe to the range's time, treated as
exact and its uncertainty folded into the range noise).

Why a CustomFactor: gtsam's native RangeFactorWithTransformBias2D models z = |.| + b (an
offset key, no scale), so a scale needs either this Python factor or pre-scaling the ranges
by a scale estimated outside the graph (re-linearised by hand, biased while it converges).
Measured on this machine (scripts/bench_smoother.py factor): about 8 us per linearisation
for this factor against 0.4-0.9 us native; iSAM2 only re-linearises the few range factors in
the window whose variables moved, so the per-update price is tens of microseconds, and the
model stays exact online. The final batch, which would evaluate every factor at every
iteration, uses native factors instead (refine.py).
"""
from __future__ import annotations

import math

import gtsam
import numpy as np


def calibrated_range_factor(pose_key, anchor_key, calib_key, offset, z, noise) -> gtsam.CustomFactor:
    """The callback runs at every linearisation of every range factor (the online pass's
    and refine's hot path): plain floats, the error and Jacobians inline, no helper call."""
    dx, dy = float(offset[0]), float(offset[1])
    z = float(z)
    cos, sin, hypot, arr = math.cos, math.sin, math.hypot, np.array

    def error(this, values, H):
        p = values.atPose2(pose_key)
        ax, ay = values.atPoint2(anchor_key).tolist()
        scale, bias = values.atVector(calib_key).tolist()
        th = p.theta()
        c, s_ = cos(th), sin(th)
        ex = p.x() + c * dx - s_ * dy - ax
        ey = p.y() + s_ * dx + c * dy - ay
        r = hypot(ex, ey)
        if H is not None:
            if r < 1e-9:  # on top of the anchor: the direction is undefined, any unit vector will do
                ux, uy = 1.0, 0.0
            else:
                ux, uy = ex / r, ey / r
            # d sensor / d(vx, vy, w) = R [I | perp(d)] with perp(d) = (-dy, dx).
            gx = ux * c + uy * s_
            gy = -ux * s_ + uy * c
            H[0] = arr([[scale * gx, scale * gy, scale * (gy * dx - gx * dy)]])
            H[1] = arr([[-scale * ux, -scale * uy]])
            H[2] = arr([[r, 1.0]])
        return arr([scale * r + bias - z])

    return gtsam.CustomFactor(noise, [pose_key, anchor_key, calib_key], error)


def bias_tie(calib_key, bias_key, sigma: float) -> gtsam.CustomFactor:
    """b' = b / s between a calibration (s, b) and the native range factors' bias variable:
    the one factor that hands the joint calibration's information to the native ranges when
    the window switches to them (one callback, not one per range)."""
    arr = np.array

    def error(this, values, H):
        s, b = values.atVector(calib_key).tolist()
        bp = values.atDouble(bias_key)
        if H is not None:
            H[0] = arr([[b / (s * s), -1.0 / s]])
            H[1] = arr([[1.0]])
        return arr([bp - b / s])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma), [calib_key, bias_key], error)


def robust(noise, kernel: str, k: float):
    kernel = kernel.lower()
    if kernel in ("none", "gaussian", ""):
        return noise
    m = gtsam.noiseModel.mEstimator
    est = {"huber": m.Huber, "tukey": m.Tukey, "cauchy": m.Cauchy}.get(kernel)
    if est is None:
        raise ValueError(f"unknown robust kernel '{kernel}' (huber, tukey, cauchy, none)")
    return gtsam.noiseModel.Robust.Create(est.Create(k), noise)


def range_noise(sigma: float, kernel: str, k: float):
    return robust(gtsam.noiseModel.Isotropic.Sigma(1, sigma), kernel, k)


_JITTER = {n: np.eye(n) * 1e-12 for n in (1, 2, 3)}


def gaussian(cov: np.ndarray):
    cov = np.asarray(cov, dtype=float)
    n = len(cov)
    cov = 0.5 * (cov + cov.T) + (_JITTER[n] if n in _JITTER else np.eye(n) * 1e-12)
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def between_factor(k1, k2, rel, cov) -> gtsam.BetweenFactorPose2:
    return gtsam.BetweenFactorPose2(k1, k2, gtsam.Pose2(*map(float, rel)), gaussian(cov))


def constant_velocity_factor(k0, k1, k2, dt1: float, dt2: float, sigma_v: float,
                             sigma_theta: float) -> gtsam.CustomFactor:
    """Without odometry: three consecutive keyframes move at a constant velocity, up to a
    white-noise acceleration. The error is the change of mean velocity between the two
    intervals, (p2 - p1) / dt2 - (p1 - p0) / dt1 (world frame), with sigma_v; and the heading's
    random walk theta2 - theta1 with sigma_theta. Position Jacobian of a Pose2 along its
    tangent (vx, vy, w): [R(theta) | 0]."""
    dt1, dt2 = float(dt1), float(dt2)
    a0, a2 = 1.0 / dt1, 1.0 / dt2
    a1 = -(a0 + a2)
    cos, sin, arr, pi = math.cos, math.sin, np.array, math.pi

    def error(this, values, H):
        p0, p1, p2 = values.atPose2(k0), values.atPose2(k1), values.atPose2(k2)
        ex = a2 * (p2.x() - p1.x()) - a0 * (p1.x() - p0.x())
        ey = a2 * (p2.y() - p1.y()) - a0 * (p1.y() - p0.y())
        eth = (p2.theta() - p1.theta() + pi) % (2.0 * pi) - pi
        if H is not None:
            for h, (p, a, w) in enumerate(((p0, a0, 0.0), (p1, a1, -1.0), (p2, a2, 1.0))):
                c, s_ = cos(p.theta()), sin(p.theta())
                H[h] = arr([[a * c, -a * s_, 0.0], [a * s_, a * c, 0.0], [0.0, 0.0, w]])
        return arr([ex, ey, eth])

    noise = gtsam.noiseModel.Diagonal.Sigmas(arr([sigma_v, sigma_v, sigma_theta], dtype=float))
    return gtsam.CustomFactor(noise, [k0, k1, k2], error)


def robot_range_factor(key_a, offset_a, key_b, offset_b, z, noise) -> gtsam.CustomFactor:
    """A range between two robots' sensors, each at an offset in its keyframe's frame:
    z = |p_a (+) o_a - p_b (+) o_b| (no calibration: the anchors' scale and offset are
    properties of the anchor end, which a robot-to-robot range does not have)."""
    ax_, ay_, bx_, by_ = float(offset_a[0]), float(offset_a[1]), float(offset_b[0]), float(offset_b[1])
    z = float(z)
    cos, sin, hypot, arr = math.cos, math.sin, math.hypot, np.array

    def error(this, values, H):
        pa, pb = values.atPose2(key_a), values.atPose2(key_b)
        ca, sa, cb, sb = cos(pa.theta()), sin(pa.theta()), cos(pb.theta()), sin(pb.theta())
        ex = pa.x() + ca * ax_ - sa * ay_ - (pb.x() + cb * bx_ - sb * by_)
        ey = pa.y() + sa * ax_ + ca * ay_ - (pb.y() + sb * bx_ + cb * by_)
        r = hypot(ex, ey)
        if H is not None:
            ux, uy = (ex / r, ey / r) if r > 1e-9 else (1.0, 0.0)
            for h, (c, s_, dx, dy, sign) in enumerate(((ca, sa, ax_, ay_, 1.0), (cb, sb, bx_, by_, -1.0))):
                gx, gy = ux * c + uy * s_, -ux * s_ + uy * c  # as in calibrated_range_factor
                H[h] = arr([[sign * gx, sign * gy, sign * (gy * dx - gx * dy)]])
        return arr([r - z])

    return gtsam.CustomFactor(noise, [key_a, key_b], error)


def pose_prior(key, pose, cov) -> gtsam.PriorFactorPose2:
    return gtsam.PriorFactorPose2(key, gtsam.Pose2(*map(float, pose)), gaussian(cov))


def anchor_prior(key, xy, cov) -> gtsam.PriorFactorPoint2:
    return gtsam.PriorFactorPoint2(key, np.asarray(xy, dtype=float), gaussian(cov))


def calib_prior(key, value, cov) -> gtsam.PriorFactorVector:
    return gtsam.PriorFactorVector(key, np.asarray(value, dtype=float), gaussian(cov))
