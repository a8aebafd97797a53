"""How an estimate is put onto ground truth before it is scored. Pure numpy.

Ranges and odometry observe neither the map frame's origin nor its rotation, so an estimate
is scored after an alignment. Which one is the user's choice (as in evo):

- ``se2``: rotation and translation fitted to every paired pose (Umeyama 1991, no scale);
  the default, and what every ATE in rosam's tables used.
- ``sim2``: the same with a scale: shows how much of the error a scale error explains
  (odometry fixes the metric scale, so the default must not fit it away).
- ``origin``: the first paired pose put on the truth's (position and heading): the error a
  user sees who starts from a known pose.
- ``first_n``: ``se2`` fitted to the first ``n`` paired poses only: drift after them counts.
- ``none``: the estimate as it is.

A time offset between estimate and truth (a clock skew, a latency) is estimated by
``time_offset``; it is reported, never applied to the scores.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ALIGNMENTS = ("se2", "sim2", "origin", "first_n", "none")


@dataclass(frozen=True)
class Rigid2D:
    """p_truth = s * R @ p_est + t (``s`` is 1 but for a Sim(2) alignment)."""

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0
    method: str = field(default="se2", compare=False)

    @classmethod
    def identity(cls) -> "Rigid2D":
        return cls(np.eye(2), np.zeros(2))

    def apply(self, xy) -> np.ndarray:
        return self.s * (np.asarray(xy, dtype=float) @ self.R.T) + self.t

    @property
    def angle(self) -> float:
        return math.atan2(self.R[1, 0], self.R[0, 0])

    def as_dict(self) -> dict:
        return {"method": self.method, "rotation_deg": math.degrees(self.angle),
                "translation_m": [float(self.t[0]), float(self.t[1])], "scale": float(self.s)}


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def align_rigid_2d(est_xy, ref_xy, with_scale: bool = False) -> Rigid2D:
    """Least-squares rotation and translation (and scale, ``with_scale``) taking ``est_xy``
    onto ``ref_xy`` (Umeyama 1991)."""
    a = np.asarray(est_xy, dtype=float)
    b = np.asarray(ref_xy, dtype=float)
    method = "sim2" if with_scale else "se2"
    if len(a) < 2:
        return Rigid2D(np.eye(2), (b.mean(0) - a.mean(0)) if len(a) else np.zeros(2), method=method)
    ma, mb = a.mean(0), b.mean(0)
    H = (a - ma).T @ (b - mb)
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    s = 1.0
    if with_scale:
        var = float(np.sum((a - ma) ** 2))
        s = float(np.sum(S * np.diag(D)) / var) if var > 0 else 1.0
    return Rigid2D(R, mb - s * (R @ ma), s, method)


def align_origin(est_pose, ref_pose) -> Rigid2D:
    """The transform putting the estimate's first pose (x, y, theta) on the truth's."""
    R = _rot(float(ref_pose[2]) - float(est_pose[2]))
    return Rigid2D(R, np.asarray(ref_pose[:2], dtype=float) - R @ np.asarray(est_pose[:2], dtype=float),
                   method="origin")


def align(est_poses, ref_poses, method: str = "se2", n: int = 0) -> Rigid2D:
    """The ``method`` alignment of paired (N, 3) poses (or (N, 2) positions but for
    ``origin``); ``n`` is the number of poses ``first_n`` fits."""
    est = np.asarray(est_poses, dtype=float)
    ref = np.asarray(ref_poses, dtype=float)
    if method == "se2":
        return align_rigid_2d(est[:, :2], ref[:, :2])
    if method == "sim2":
        return align_rigid_2d(est[:, :2], ref[:, :2], with_scale=True)
    if method == "origin":
        return align_origin(est[0], ref[0]) if len(est) else Rigid2D(np.eye(2), np.zeros(2), method="origin")
    if method == "first_n":
        k = max(int(n), 1)
        T = align_rigid_2d(est[:k, :2], ref[:k, :2])
        return Rigid2D(T.R, T.t, 1.0, "first_n")
    if method == "none":
        return Rigid2D(np.eye(2), np.zeros(2), method="none")
    raise ValueError(f"unknown alignment {method!r}; known: {', '.join(ALIGNMENTS)}")


def time_offset(est_t, est_xy, truth, max_offset_s: float, step_s: float) -> tuple[float, float]:
    """(offset, aligned RMSE there): the shift ``dt`` for which the estimate at time t best
    matches the truth at t + dt, each shift scored after its own SE(2) fit.

    A grid search over [-max_offset_s, max_offset_s] and a parabola through the best point and
    its neighbours: the RMSE curve is smooth near its minimum, and a grid alone would quantise
    the answer to ``step_s``. NaN when fewer than 3 poses overlap the truth at every shift."""
    t = np.asarray(est_t, dtype=float)
    xy = np.asarray(est_xy, dtype=float)
    g = truth.trajectory
    # only the times inside the truth's span at every shift, so each shift scores the same poses
    keep = truth.scored(t - max_offset_s) & truth.scored(t + max_offset_s)
    if keep.sum() < 3 or step_s <= 0:
        return float("nan"), float("nan")
    t, xy = t[keep], xy[keep]

    def cost(dt: float) -> float:
        ref = g.positions_at(t + dt)
        T = align_rigid_2d(xy, ref)
        return float(np.sqrt(np.mean(np.sum((T.apply(xy) - ref) ** 2, axis=1))))

    shifts = np.arange(-max_offset_s, max_offset_s + 0.5 * step_s, step_s)
    costs = np.array([cost(s) for s in shifts])
    i = int(np.argmin(costs))
    best = float(shifts[i])
    if 0 < i < len(shifts) - 1:
        c0, c1, c2 = costs[i - 1], costs[i], costs[i + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            best += 0.5 * step_s * (c0 - c2) / den
    return best, cost(best)
