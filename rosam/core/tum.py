"""TUM trajectory files: one line `t x y z qx qy qz qw` per pose, z = 0, yaw as a quaternion
about z. evo and most SLAM tools read them. Written whole (``write_text_atomic``): a planted
symlink is replaced, not followed."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .files import write_text_atomic
from .trajectory import Trajectory


def write_tum(path: str | Path, traj: Trajectory) -> None:
    # Python floats, not numpy scalars: formatting those costs twice as much per line
    sin, cos = math.sin, math.cos
    lines = [f"{t:.9f} {x:.6f} {y:.6f} 0 0 0 {sin(th / 2):.9f} {cos(th / 2):.9f}\n"
             for t, (x, y, th) in zip(np.asarray(traj.t).tolist(), np.asarray(traj.poses).tolist())]
    write_text_atomic(path, "".join(lines))


def read_tum(path: str | Path) -> Trajectory:
    rows = np.loadtxt(path, ndmin=2)
    if rows.size == 0:
        return Trajectory.empty()
    yaw = 2.0 * np.arctan2(rows[:, 6], rows[:, 7])
    return Trajectory(rows[:, 0], np.column_stack([rows[:, 1], rows[:, 2], yaw]))
