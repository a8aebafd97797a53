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


def read_tum_lenient(path: str | Path) -> tuple[Trajectory, int, str | None]:
    """A TUM file given by a user (``--gt``): (trajectory, lines skipped, the first skipped
    line's problem). Comments and blank lines are not counted; a line without eight numbers, or
    with a non-finite one, is skipped and counted, never a traceback. Rows sorted by time, as
    interpolation needs."""
    from .errors import RosamError

    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RosamError(f"ground truth file not found: {path}") from None
    except UnicodeDecodeError:
        raise RosamError(f"ground truth file {path} is not a TUM text file") from None
    except OSError as e:
        raise RosamError(f"cannot read ground truth file {path}: {e.strerror}") from None
    rows, bad, first = [], 0, None
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            v = [float(x) for x in s.replace(",", " ").split()]
        except ValueError:
            v = []
        if len(v) != 8 or not all(math.isfinite(x) for x in v):
            bad += 1
            first = first or f"line {n}: expected 't x y z qx qy qz qw', got {s[:60]!r}"
            continue
        rows.append(v)
    if not rows:
        raise RosamError(f"ground truth file {path} has no TUM pose line ('t x y z qx qy qz qw')"
                         + (f"; {bad} line(s) unreadable, {first}" if bad else ""))
    a = np.array(sorted(rows, key=lambda r: r[0]))
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    # the heading of a 3-D orientation (mocap truth has a little roll and pitch)
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return Trajectory(a[:, 0], np.column_stack([a[:, 1], a[:, 2], yaw])), bad, first
