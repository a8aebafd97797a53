"""Relative pose error (RPE): how wrong the estimate's motion is over a fixed stretch, which
no alignment can hide or create (Sturm et al. 2012; evo's `evo_rpe`). Pure numpy.

For each paired pose i (estimate P, truth Q interpolated at the estimate's times) the pair
(i, j) takes the first j at least ``delta`` further on: ``delta`` metres of the truth's path
(per distance) or ``delta`` seconds (per time). The error of the pair is the SE(2) pose
    E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j),
whose translation norm and rotation angle are the RPE's two parts. Every pose starts a pair
(evo's ``--all_pairs``): with a few hundred poses, one pair per stretch would leave a handful.
"""
from __future__ import annotations

import numpy as np

from rosam.core.se2 import between_many
from rosam.core.source import GroundTruth
from rosam.core.trajectory import Trajectory


def paired_poses(traj: Trajectory, gt: GroundTruth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, estimate poses, truth poses at those times) inside the truth's scored span."""
    keep = gt.scored(traj.t)
    return traj.t[keep], traj.poses[keep], gt.trajectory.poses_at(traj.t[keep])


def pairs_by_distance(ref_xy: np.ndarray, delta_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(i, j): j the first pose at least ``delta_m`` of path after i."""
    steps = np.linalg.norm(np.diff(ref_xy, axis=0), axis=1) if len(ref_xy) > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    return _first_after(s, delta_m)


def pairs_by_time(t: np.ndarray, delta_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(i, j): j the first pose at least ``delta_s`` after i."""
    return _first_after(np.asarray(t, dtype=float), delta_s)


def _first_after(s: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    # s is non-decreasing: searchsorted finds, for each i, the first j with s[j] >= s[i] + delta
    j = np.searchsorted(s, s + delta, side="left")
    i = np.arange(len(s))
    ok = j < len(s)
    return i[ok], j[ok]


def relative_errors(est: np.ndarray, ref: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(K, 3) SE(2) errors E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) as (x, y, theta)."""
    if len(i) == 0:
        return np.zeros((0, 3))
    d_est = between_many(est[i], est[j])
    d_ref = between_many(ref[i], ref[j])
    return between_many(d_ref, d_est)  # d_ref^-1 d_est, angle wrapped


def _summary(E: np.ndarray, delta: float, unit: str) -> dict:
    if len(E) == 0:
        return {"delta": delta, "unit": unit, "pairs": 0, "trans_rmse_m": None, "trans_mean_m": None,
                "trans_max_m": None, "rot_rmse_deg": None, "rot_mean_deg": None}
    tr = np.linalg.norm(E[:, :2], axis=1)
    rot = np.degrees(np.abs(E[:, 2]))
    return {"delta": delta, "unit": unit, "pairs": int(len(E)),
            "trans_rmse_m": float(np.sqrt(np.mean(tr ** 2))), "trans_mean_m": float(tr.mean()),
            "trans_max_m": float(tr.max()),
            "rot_rmse_deg": float(np.sqrt(np.mean(rot ** 2))), "rot_mean_deg": float(rot.mean())}


def rpe(traj: Trajectory, gt: GroundTruth, delta: float, unit: str = "m") -> dict:
    """RPE of ``traj`` over stretches of ``delta`` metres (``unit="m"``) or seconds (``"s"``)."""
    t, est, ref = paired_poses(traj, gt)
    if unit == "m":
        i, j = pairs_by_distance(ref[:, :2], delta)
    elif unit == "s":
        i, j = pairs_by_time(t, delta)
    else:
        raise ValueError(f"RPE unit must be 'm' or 's', got {unit!r}")
    return _summary(relative_errors(est, ref, i, j), delta, unit)


def rpe_series(traj: Trajectory, gt: GroundTruth, delta: float, unit: str = "m") -> tuple[np.ndarray, np.ndarray]:
    """(start times, translational RPE of each pair), for the report's plot."""
    t, est, ref = paired_poses(traj, gt)
    i, j = pairs_by_distance(ref[:, :2], delta) if unit == "m" else pairs_by_time(t, delta)
    E = relative_errors(est, ref, i, j)
    return t[i], np.linalg.norm(E[:, :2], axis=1) if len(E) else np.zeros(0)
