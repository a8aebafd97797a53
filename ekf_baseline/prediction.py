"""The EKF's prediction: odometry increments as the control, constant velocity between them.

Odometry events carry the full SE(2) increment (dx forward, dy to the left, dtheta) since
the previous one. Between odometry events the pose is brought to each range's time with the
odometry's last velocities (forward and turn in the state's v, w, the sideways speed as a
control outside it), at most one usual odometry interval ahead; what was extrapolated is
taken back from the next increment (its remainder E^-1 U is applied), so the poses add up to
the odometry exactly however its stamps jitter. Without odometry the seed's
constant-velocity model runs with v, w a random walk.

Process noise: the time-based Q (q_xy, q_theta per step at predict_rate_hz) plus the
per-distance wheel model, or, when an increment states its covariance, that covariance in
place of both for its step.
"""
from __future__ import annotations

import math
import statistics
from collections import deque

import numpy as np

from rosam.core import se2
from rosam.core.events import OdometryEvent

from .config import NoiseConfig
from .filter import KalmanFilter
from .models import constant_velocity_motion, odometry_motion, odometry_noise, stated_noise

INTERVALS_KEPT = 5  # odometry intervals whose median is the usual one
# An interval is kept within [1/2, 2] x the usual one: stamped on arrival (live), one interval
# can be a few ms while the increment covers the usual one, and v = d / that interval would
# throw the extrapolation to the next range far off.
INTERVAL_CLAMP = 2.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Prediction:
    """One robot's prediction. ``at``: the first index of its block [x, y, theta, v, w] in the
    state (0 for one robot; the owner moves it when entries before it leave). ``step_noise``:
    None, or ``f(prediction, steps, t) -> variance per entry`` that replaces the per-step Q of
    every entry for a step of ``steps`` ending at ``t`` (several robots share the state)."""

    def __init__(self, kf: KalmanFilter, cfg: NoiseConfig, at: int = 0, step_noise=None):
        self.kf = kf
        self.cfg = cfg
        self.at = at
        self.step_noise = step_noise
        self.t_pose: float | None = None  # the time the pose in x refers to
        self.t_odom: float | None = None  # end of the last odometry interval
        self.has_odometry = False
        self._intervals: deque = deque(maxlen=INTERVALS_KEPT)
        self._extrapolated = np.zeros(3)  # SE(2) increment extrapolated since the last odometry
        self._lateral_v = 0.0
        self._stated = False  # the last increment stated its covariance
        self._wheel_model = any(s > 0.0 for s in (cfg.odom_sigma_d, cfg.odom_sigma_lateral,
                                                   cfg.odom_sigma_h_per_m, cfg.odom_sigma_h_per_rad))
        kf.set_process_noise(at + 3, cfg.q_v ** 2)  # random walk of v, w until odometry drives them
        kf.set_process_noise(at + 4, cfg.q_w ** 2)
        # The odometry's noise is its model's (or statement's) times ``odom_factor``, learnt
        # from the ranges (rosam.core.noise_scale); ``D`` is d P_pose / d odom_factor, the
        # sensitivity of the pose covariance to it, carried like P (F D F^T + Q, and the
        # update's (I - K H) D (I - K H)^T in the EKF).
        self.odom_factor = 1.0
        self.D = np.zeros((3, 3))

    def _add_odometry_noise(self, Q: np.ndarray, dx_dtheta: float, dy_dtheta: float) -> np.ndarray:
        F = np.eye(3)
        F[0, 2], F[1, 2] = dx_dtheta, dy_dtheta
        self.D = F @ self.D @ F.T + Q
        return self.odom_factor * Q

    def _pose_noise(self, steps: float, theta: float, motion) -> np.ndarray:
        cfg = self.cfg
        Q = np.diag([cfg.q_xy ** 2 * steps, cfg.q_xy ** 2 * steps, cfg.q_theta ** 2 * steps])
        if self._wheel_model and motion is not None:
            Q += odometry_noise(theta, *motion, cfg.odom_sigma_d, cfg.odom_sigma_lateral,
                                cfg.odom_sigma_h_per_m, cfg.odom_sigma_h_per_rad)
        return Q

    def to_time(self, t: float) -> None:
        """Constant-velocity prediction to ``t`` (a range's time)."""
        if self.has_odometry and self._intervals:
            # At most one usual odometry interval past the last increment: when odometry
            # stalls, the robot is not driven on at its last speed.
            t = min(t, max(self.t_pose, self.t_odom + statistics.median(self._intervals)))
        dt = t - self.t_pose
        if dt <= 0.0:
            return
        a, x = self.at, self.kf.x
        theta, v, w = float(x[a + 2]), float(x[a + 3]), float(x[a + 4])
        robot, F = constant_velocity_motion(x[a:a + 5], dt, self._lateral_v)
        robot[2] = _wrap(robot[2])
        steps = dt * self.cfg.predict_rate_hz
        Q = None
        if self.has_odometry:
            step = (v * dt, self._lateral_v * dt, w * dt)
            self._extrapolated = se2.compose(self._extrapolated, step)
            # the next increment's stated covariance covers this part of its interval too
            Q = None if self._stated else self._pose_noise(steps, theta, step)
            if Q is not None:
                Q = self._add_odometry_noise(Q, F[0, 2], F[1, 2])
        else:
            Q = self._pose_noise(steps, theta, None)
        self.kf.predict(robot, F[0, 2], F[1, 2], steps, Q, cv=(F[0, 3], F[1, 3], F[2, 4]), at=a,
                        step_noise=self._step_noise(steps, t))
        self.t_pose = t

    def _step_noise(self, steps: float, t: float):
        return None if self.step_noise is None else self.step_noise(self, steps, t)

    def odometry(self, ev: OdometryEvent, cov: np.ndarray | None) -> None:
        """Apply what is left of the increment after the extrapolation since the last one;
        v, w (and the sideways speed) are then the odometry's."""
        kf, cfg, a = self.kf, self.cfg, self.at
        interval = ev.t - self.t_odom if self.t_odom is not None else 0.0
        dt = max(ev.t - self.t_pose, 0.0)
        U = (ev.dx, ev.dy, ev.dtheta)
        rest = se2.between(self._extrapolated, U) if np.any(self._extrapolated) else U
        self._extrapolated = np.zeros(3)
        theta = float(kf.x[a + 2])
        robot, F = odometry_motion(kf.x[a:a + 5], rest[0], rest[1], rest[2])
        robot[2] = _wrap(robot[2])
        steps = dt * cfg.predict_rate_hz
        Q = stated_noise(theta, cov) if cov is not None else self._pose_noise(steps, theta, rest)
        kf.predict(robot, F[0, 2], F[1, 2], steps, self._add_odometry_noise(Q, F[0, 2], F[1, 2]), at=a,
                   step_noise=self._step_noise(steps, ev.t))
        span = interval if interval > 0.0 else dt
        if interval > 0.0:
            self._intervals.append(interval)
            typical = statistics.median(self._intervals)
            span = min(max(interval, typical / INTERVAL_CLAMP), INTERVAL_CLAMP * typical)
        # v and w are now the odometry's, not estimated: their correlations go.
        kf.x[a + 3] = ev.dx / span if span > 0.0 else 0.0
        kf.x[a + 4] = ev.dtheta / span if span > 0.0 else 0.0
        self._lateral_v = ev.dy / span if span > 0.0 else 0.0
        kf.decorrelate(a + 3, 2, np.eye(2) * cfg.q_other)
        if not self.has_odometry:
            kf.set_process_noise(a + 3, cfg.q_other)
            kf.set_process_noise(a + 4, cfg.q_other)
        self.has_odometry = True
        self._stated = cov is not None
        self.t_odom = self.t_pose = ev.t
