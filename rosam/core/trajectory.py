"""Timed 2-D trajectories (x, y, theta) and interpolation on them."""
from __future__ import annotations

from array import array
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np


def wrap_angle(a):
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass
class Trajectory:
    """Poses at times: ``t`` has shape (N,), ``poses`` shape (N, 3) as x, y, theta."""

    t: np.ndarray
    poses: np.ndarray

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 3)
        if len(self.t) != len(self.poses):
            raise ValueError("trajectory times and poses differ in length")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def xy(self) -> np.ndarray:
        return self.poses[:, :2]

    @classmethod
    def empty(cls) -> "Trajectory":
        return cls(np.zeros(0), np.zeros((0, 3)))

    def positions_at(self, times) -> np.ndarray:
        """Linearly interpolated positions at ``times`` (clamped at the ends)."""
        times = np.asarray(times, dtype=float)
        return np.column_stack(
            [np.interp(times, self.t, self.poses[:, 0]), np.interp(times, self.t, self.poses[:, 1])]
        )

    def poses_at(self, times) -> np.ndarray:
        """Interpolated poses at ``times``; heading interpolated on the unwrapped angle."""
        times = np.asarray(times, dtype=float)
        th = np.interp(times, self.t, np.unwrap(self.poses[:, 2]))
        return np.column_stack([self.positions_at(times), wrap_angle(th)])

    def span(self, t0: float, t1: float) -> "Trajectory":
        keep = (self.t >= t0) & (self.t <= t1)
        return Trajectory(self.t[keep], self.poses[keep])


class TrajectoryRecorder:
    """Appends poses one at a time into flat double arrays: 32 bytes a pose, no per-pose
    Python objects, so a day-long live run stays small."""

    def __init__(self):
        self._t = array("d")
        self._p = array("d")

    def append(self, t: float, pose) -> None:
        self._t.append(float(t))
        self._p.extend((float(pose[0]), float(pose[1]), float(pose[2])))

    def __len__(self) -> int:
        return len(self._t)

    def pose_at(self, t: float):
        """The last pose recorded at or before ``t`` (times are appended in order), or None."""
        i = bisect_right(self._t, float(t)) - 1
        return None if i < 0 else np.array(self._p[3 * i:3 * i + 3], dtype=float)

    def last(self) -> tuple[float, tuple[float, float, float]]:
        """The latest (t, pose), for writers that stream poses as they come."""
        return self._t[-1], (self._p[-3], self._p[-2], self._p[-1])

    def trajectory(self) -> Trajectory:
        if not self._t:
            return Trajectory.empty()
        return Trajectory(np.frombuffer(self._t, dtype=float).copy(),
                          np.frombuffer(self._p, dtype=float).reshape(-1, 3).copy())
