"""Do the covariances mean what they say? Pose and anchor NEES against ground truth. Pure numpy.

NEES_k = e_k^T P_k^-1 e_k for the error e_k of an estimate whose covariance P_k the estimator
reported with it; a consistent estimator averages the dimension (3 for a pose, 2 for an
anchor). Far above, the ellipses are too small (over-confident); far below, too large.

Both are scored in the truth's frame after the alignment the ATE used: the error is the aligned
estimate minus the truth, the covariance rotated with it (an estimate's frame is arbitrary, and
its covariance is a world-frame one, as every consumer reads ``Estimate.cov``). The heading error
is the estimate's heading turned by the alignment's rotation, minus the truth's, wrapped.
The formula is the one scripts/pose_nees.py uses on sims; here it reaches metrics.json.
"""
from __future__ import annotations

import numpy as np

from rosam.alignment import Rigid2D
from rosam.core.source import GroundTruth
from rosam.core.trajectory import Trajectory, wrap_angle


def nees(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Row-wise e_k^T P_k^-1 e_k for (N, d) errors and (N, d, d) covariances; pinv, since a
    covariance may be singular in one direction (a heading the data fixed exactly)."""
    if len(e) == 0:
        return np.zeros(0)
    return np.einsum("ni,nij,nj->n", e, np.linalg.pinv(P), e)


def _summary(values: np.ndarray, dof: int) -> dict:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"mean": None, "median": None, "count": 0, "dof": dof}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "count": int(v.size), "dof": dof}


def pose_nees(traj: Trajectory, covs: np.ndarray, gt: GroundTruth, T: Rigid2D) -> dict:
    """NEES of the online poses (x, y, theta; dof 3) and of their positions alone (dof 2),
    over the poses that came with a finite covariance inside the truth's scored span."""
    covs = np.asarray(covs, dtype=float).reshape(-1, 3, 3)
    if len(covs) != len(traj):  # a run recorded without covariances (a test's stand-in)
        covs = np.full((len(traj), 3, 3), np.nan)
    keep = gt.scored(traj.t) & np.isfinite(covs).all(axis=(1, 2))
    poses, P = traj.poses[keep], covs[keep]
    ref = gt.trajectory.poses_at(traj.t[keep])
    e = np.column_stack([T.apply(poses[:, :2]) - ref[:, :2], wrap_angle(poses[:, 2] + T.angle - ref[:, 2])]) \
        if len(poses) else np.zeros((0, 3))
    G = np.eye(3)
    G[:2, :2] = T.s * T.R
    P = G @ P @ G.T
    out = _summary(nees(e, P), 3)
    out["position"] = _summary(nees(e[:, :2], P[:, :2, :2]), 2)
    return out


def anchor_nees(anchors: dict, gt: GroundTruth, T: Rigid2D) -> dict:
    """NEES (dof 2) of each estimated anchor with a covariance and a true position."""
    per = {}
    for aid, a in sorted(anchors.items()):
        if aid not in gt.anchors or a.cov is None:
            continue
        cov = np.asarray(a.cov, dtype=float)
        if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
            continue
        R = T.s * T.R
        e = T.apply(np.asarray(a.xy, dtype=float)[None])[0] - np.asarray(gt.anchors[aid], dtype=float)
        per[aid] = float(nees(e[None], (R @ cov @ R.T)[None])[0])
    out = _summary(np.array(list(per.values())), 2)
    out["per_anchor"] = per
    return out
