"""Timed 2-D trajectories (x, y, theta) and interpolation on them."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rosam.core.spill import SpillRows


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
    """Appends poses one at a time into flat double rows: 32 bytes a pose, no per-pose Python
    objects; with ``spill`` (a live source) all but the newest chunk on disk
    (rosam.core.spill), so a day-long live run's memory stays flat."""

    def __init__(self, spill: bool = False):
        self._rows = SpillRows(4, spill)  # t, x, y, theta

    def append(self, t: float, pose) -> None:
        self._rows.append((float(t), float(pose[0]), float(pose[1]), float(pose[2])))

    def __len__(self) -> int:
        return len(self._rows)

    def pose_at(self, t: float):
        """The last pose recorded at or before ``t`` (times are appended in order), or None."""
        if not self._rows:
            return None
        R = self._rows.array()
        i = int(np.searchsorted(R[:, 0], float(t), side="right")) - 1
        return None if i < 0 else R[i, 1:].copy()

    def last(self) -> tuple[float, tuple[float, float, float]]:
        """The latest (t, pose), for writers that stream poses as they come."""
        r = self._rows.last()
        return float(r[0]), (float(r[1]), float(r[2]), float(r[3]))

    def trajectory(self) -> Trajectory:
        if not self._rows:
            return Trajectory.empty()
        R = self._rows.array()
        return Trajectory(R[:, 0].copy(), R[:, 1:].copy())
