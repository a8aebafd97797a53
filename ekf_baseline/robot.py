"""One robot's part of the EKF: what the filter keeps per robot, beside the state it shares.

The robot's block [x, y, theta, v, w] sits in the filter's state from index ``at`` (0 for one
robot; in a joint state of several robots, wherever it joined, moved down when entries before
it leave). Its prediction (odometry, constant velocity), the factor learnt on its odometry's
noise, its integrated odometry heading (the weak heading gauge), the median pre-filter and the
consistency of its own ranges, and its trajectory are its own; the anchors, the range
calibration and the ranges' noise are shared by every robot.
"""
from __future__ import annotations

from rosam.core.noise_scale import NoiseScale
from rosam.core.trajectory import TrajectoryRecorder

from .config import EKFConfig
from .consistency import RangeConsistency
from .filter import KalmanFilter
from .median import MedianPrefilter
from .prediction import Prediction

ROBOT = 5  # x, y, theta, v, w


class RobotPart:
    def __init__(self, kf: KalmanFilter, cfg: EKFConfig, heading: float, spill: bool, at: int = 0,
                 step_noise=None, robot=None):
        self.robot = robot  # its id (None: the robot of a stream of one)
        self.prediction = Prediction(kf, cfg.noise, at, step_noise)
        n = cfg.noise
        self.odom_scale = NoiseScale(n.odometry_factor_min, n.odometry_factor_max, n.odometry_factor_prior,
                                     n.range_sigma_window, n.odometry_factor_adaptive)
        c = cfg.consistency
        self.consistency = RangeConsistency(c.window, c.median_ratio_max, c.enabled, c.persist_windows)
        self.median = MedianPrefilter(cfg.gate.median_window, cfg.gate.median_max_age_s)
        self.heading_odom = float(heading)
        self.track = TrajectoryRecorder(spill=spill)  # live: its rows on disk, memory flat

    @property
    def at(self) -> int:
        return self.prediction.at

    @at.setter
    def at(self, i: int) -> None:
        self.prediction.at = i

    def removed(self, i: int, k: int) -> None:
        """Entries i..i+k left the state: a block after them moves down."""
        if self.at > i:
            self.at -= k
