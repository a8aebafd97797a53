"""The heading from motion: where a robot pointed at its start, from its first metres of
motion and the ranges measured on the way to known anchors (numpy and math only).

Ranges fix positions, never a heading. Once the robot has moved, the path dead-reckoned from
the start position with heading 0 is the true path turned about the start by the unknown
start heading; the turn that best explains the ranges to the known anchors is that heading.
Every range counts (not only two position fixes), the sensor's lever arm is wherever the
caller put it in the sensor positions, and it holds for any path shape (a curve, a
sideways-moving platform, reversing). A robust (Cauchy) cost keeps a multipath range from
turning the answer; a grid over the whole circle, then a finer one, finds its minimum
without a start guess (the cost has a mirror-like second basin on short straight paths).

One procedure for both estimators: the smoother turns its start-up window by it, the EKF's
start hold (``HeadingFromMotion``) starts the filter with it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .se2 import integrate
from .trajectory import wrap_angle

MIN_HEADING_SIGMA = 0.05  # rad: the odometry's own direction is not exact either
COARSE_STEPS = 72  # 5 degree grid over the whole circle
FINE_HALF_WIDTH = 0.1  # rad either side of the coarse minimum ...
FINE_STEPS = 41  # ... in 0.005 rad steps
POLISH_ITERATIONS = 20


def heading_from_ranges(start_xy, sensor_xy, anchor_xy, ranges, range_sigma: float) -> tuple[float, float] | None:
    """(start heading, its sigma) from ranges to known anchors: ``sensor_xy`` (N, 2) are
    where they were measured, dead-reckoned with heading 0 at ``start_xy``; ``anchor_xy``
    (N, 2) the anchor of each range. None with fewer than 3 ranges.

    The grid turns the path about ``start_xy``; the polish then also lets the path shift, so
    an error of the start fix (the pivot) does not turn into a heading error. The sigma is
    the heading's marginal from the polish's normal equations (range noise only)."""
    fit = start_misfit(start_xy, sensor_xy, anchor_xy, ranges, range_sigma)
    return None if fit is None else (fit.turn, fit.turn_sigma_at(range_sigma))


@dataclass
class StartMisfit:
    """How far a dead-reckoned start must turn (about the start) and shift to explain the
    ranges to known anchors, with the covariance of both from the fit: the unit in which a
    stated start pose is judged."""

    turn: float  # rad
    shift: np.ndarray  # (2,) m
    shift_cov: np.ndarray  # (2, 2) m^2
    noise_sigma: float  # m: the range noise the covariance was scaled by
    turn_var_per_unit: float  # the turn's variance per unit range noise variance

    def turn_sigma_at(self, range_sigma: float) -> float:
        """The turn's sigma for ranges of noise ``range_sigma`` (rad, at most pi)."""
        var = self.turn_var_per_unit * range_sigma ** 2
        return min(math.sqrt(var) if var > 0 and math.isfinite(var) else math.pi, math.pi)

    @property
    def turn_sigma(self) -> float:
        return self.turn_sigma_at(self.noise_sigma)

    def sigmas(self, pose_cov_xy=None) -> tuple[float, float]:
        """(turn, shift) in sigmas; ``pose_cov_xy`` the stated start's own position covariance."""
        c = self.shift_cov + (np.zeros((2, 2)) if pose_cov_xy is None else np.asarray(pose_cov_xy, dtype=float))
        try:
            d2 = float(self.shift @ np.linalg.solve(c, self.shift))
        except np.linalg.LinAlgError:
            d2 = 0.0
        return abs(self.turn) / max(self.turn_sigma, MIN_HEADING_SIGMA), math.sqrt(max(d2, 0.0))


def start_misfit(start_xy, sensor_xy, anchor_xy, ranges, range_sigma: float) -> StartMisfit | None:
    """``heading_from_ranges``' fit whole: the turn and the shift, their covariance scaled by
    the larger of ``range_sigma`` and the fit's own robust residual spread (a stated range
    sigma is not taken at its word). None with fewer than 3 ranges."""
    p = np.asarray(sensor_xy, dtype=float).reshape(-1, 2)
    a = np.asarray(anchor_xy, dtype=float).reshape(-1, 2)
    z = np.asarray(ranges, dtype=float).reshape(-1)
    if len(z) < 3:
        return None
    s0 = np.asarray(start_xy, dtype=float)
    rel = p - s0

    def predicted(dth: float, shift) -> np.ndarray:
        c, s = math.cos(dth), math.sin(dth)
        return s0 + shift + np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]])

    def cost(dth: float, shift=(0.0, 0.0)) -> float:
        r = np.linalg.norm(predicted(dth, shift) - a, axis=1) - z
        return float(np.sum(np.log1p((r / range_sigma) ** 2)))  # Cauchy: outliers bounded

    best = min(np.linspace(-math.pi, math.pi, COARSE_STEPS, endpoint=False), key=cost)
    best = float(min(best + np.linspace(-FINE_HALF_WIDTH, FINE_HALF_WIDTH, FINE_STEPS), key=cost))
    x = np.array([best, 0.0, 0.0])  # heading, shift
    H = np.eye(3)
    for _ in range(POLISH_ITERATIONS):
        q = predicted(x[0], x[1:])
        d = np.maximum(np.linalg.norm(q - a, axis=1), 1e-6)
        f = d - z
        u = (q - a) / d[:, None]
        turned = q - s0 - x[1:]  # R rel: its derivative in the heading is its perpendicular
        J = np.column_stack([u[:, 0] * -turned[:, 1] + u[:, 1] * turned[:, 0], u])
        w = 1.0 / (1.0 + (f / range_sigma) ** 2)
        H = (J * w[:, None]).T @ J
        try:
            step = np.linalg.solve(H + 1e-9 * np.eye(3), -(J * w[:, None]).T @ f)
        except np.linalg.LinAlgError:
            break
        x = x + step
        if np.max(np.abs(step)) < 1e-8:
            break
    if not (np.all(np.isfinite(x)) and cost(x[0], x[1:]) <= cost(best)):
        x = np.array([best, 0.0, 0.0])
    q = predicted(x[0], x[1:])
    res = np.linalg.norm(q - a, axis=1) - z
    spread = 1.4826 * float(np.median(np.abs(res - np.median(res))))
    unit = max(range_sigma, spread) if math.isfinite(spread) else range_sigma
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        Hi = np.diag([np.inf, np.inf, np.inf])
    C = Hi * unit ** 2
    shift_cov = C[1:, 1:] if np.all(np.isfinite(C[1:, 1:])) else np.eye(2) * 1e12
    return StartMisfit(float(wrap_angle(x[0])), np.asarray(x[1:], dtype=float).copy(),
                       0.5 * (shift_cov + shift_cov.T), unit, float(Hi[0, 0]))


class HeadingFromMotion:
    """Collects odometry and ranges to known anchors from the first position fix on, and
    turns them into the start heading once the fixes have moved ``baseline_m``.

    The odometry is integrated in the frame of the first fix (heading 0 there); each range
    is kept with the position it was measured at in that frame.
    """

    def __init__(self, baseline_m: float, range_sigma: float):
        self.baseline_m = baseline_m
        self.range_sigma = range_sigma
        self._pose = np.zeros(3)  # odometry since the first fix, heading 0 there
        self._at: list[np.ndarray] = []
        self._anchor: list[tuple[float, float]] = []
        self._range: list[float] = []

    def add_odometry(self, event) -> None:
        self._pose = integrate(self._pose, event)

    def add_range(self, anchor_xy, range_m: float) -> None:
        self._at.append(self._pose[:2].copy())
        self._anchor.append((float(anchor_xy[0]), float(anchor_xy[1])))
        self._range.append(float(range_m))

    def estimate(self, first_xy, first_cov, xy, cov) -> tuple[float, float] | None:
        """(heading at the first fix, its sigma) once the fixes are ``baseline_m`` apart."""
        first_xy = np.asarray(first_xy, dtype=float)
        chord = math.hypot(*(np.asarray(xy, dtype=float) - first_xy))
        if chord < self.baseline_m:
            return None
        found = heading_from_ranges(first_xy, first_xy + np.asarray(self._at).reshape(-1, 2), self._anchor,
                                    self._range, self.range_sigma)
        if found is None:
            return None
        # The turn is about the first fix, so its error turns the path too: a fix of sigma s
        # seen from a chord of length L gives about s / L in heading (both fixes: sqrt(2) s / L).
        s = math.sqrt(max(float(np.trace(first_cov) + np.trace(cov)), 0.0) / 2.0)
        return found[0], max(found[1], 2.0 * s / chord, MIN_HEADING_SIGMA)
