"""Metrics of a run of several robots: each robot scored on its own truth with its own
alignment, and all robots together under one common alignment, so that how the robots are
placed relative to each other counts (two right tracks placed 5 m apart are a wrong map).
Pure numpy, beside ``rosam.metrics``.
"""
from __future__ import annotations

import math

import numpy as np

from rosam.alignment import Rigid2D
from rosam.alignment import align as fit_alignment
from rosam.core.source import GroundTruth
from rosam.core.trajectory import Trajectory


def robot_truth(gt: GroundTruth | None, robot) -> GroundTruth | None:
    """``robot``'s own ground truth (the anchors' truth shared), or None without one."""
    if gt is None:
        return None
    traj = gt.robots.get(robot) if robot is not None else None
    if traj is None:
        return None
    return GroundTruth(traj, gt.anchors, gt.valid_from)


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def joint_ate(trajs: dict, truths: dict, method: str = "se2", n: int = 10) -> tuple[float, Rigid2D]:
    """(ATE over every robot's poses together, the one alignment fitted to all of them).
    ``trajs`` and ``truths``: robot -> Trajectory / GroundTruth; robots without either are
    left out. NaN when fewer than 3 poses pair up."""
    est, ref = [], []
    for r, traj in trajs.items():
        gt = truths.get(r)
        if traj is None or gt is None or len(traj) == 0:
            continue
        keep = gt.scored(traj.t)
        if not np.any(keep):
            continue
        est.append(traj.poses[keep])
        ref.append(gt.trajectory.poses_at(traj.t[keep]) if method == "origin" else gt.trajectory.positions_at(traj.t[keep]))
    if not est or sum(len(e) for e in est) < 3:
        return float("nan"), Rigid2D.identity()
    E, R = np.vstack(est), np.vstack(ref)
    T = fit_alignment(E, R, method, n)
    err = T.apply(E[:, :2]) - R[:, :2]
    return float(np.sqrt(np.mean(np.sum(err * err, axis=1)))), T


def robots_metrics(run, result, how: dict, ate) -> tuple[dict, dict]:
    """(``robots`` entry: robot -> its figures, the joint figures over all robots: ATE online,
    final and refined under one common alignment, and that final alignment as ``T``)."""
    gt = result.source.meta.ground_truth
    truths = {r: robot_truth(gt, r) for r in run.robots}
    out: dict = {}
    online = {r: rr.online.trajectory() for r, rr in run.robots.items()}
    final = {r: rr.final if rr.final is not None else Trajectory.empty() for r, rr in run.robots.items()}
    refined = {r: rr.refined for r, rr in run.robots.items() if rr.refined is not None and len(rr.refined)}
    for r, rr in run.robots.items():
        g = truths[r]
        s = rr.stats
        m = {"ate_online_m": None, "ate_final_m": None, "ate_refined_m": None,
             "ranges_used": s.get("ranges_used"), "ranges_rejected": s.get("ranges_rejected"),
             "inter_robot_ranges_used": int(s.get("inter_robot_ranges_used") or 0),
             "poses_online": len(online[r]), "poses_final": len(final[r])}
        if g is not None and len(g.trajectory):
            for key, traj in (("ate_online_m", online[r]), ("ate_final_m", final[r]), ("ate_refined_m", refined.get(r))):
                if traj is not None and len(traj):
                    m[key] = _num(ate(traj, g, **how)[0])
        out["" if r is None else str(r)] = m
    method, n = _method(how)
    joint = {}
    for key, trajs in (("ate_online_m", online), ("ate_final_m", final), ("ate_refined_m", refined)):
        a, T = joint_ate(trajs, truths, method, n) if trajs else (float("nan"), Rigid2D.identity())
        joint[key] = _num(a)
        if key == "ate_final_m" or (key == "ate_refined_m" and joint[key] is not None):
            joint["T"] = T
    return out, joint


def _method(how: dict) -> tuple[str, int]:
    align = how.get("align", True)
    method = ("se2" if align else "none") if isinstance(align, bool) else align
    return method, int(how.get("n", 10))


def robot_residuals(run, best, best_est, ranges, residuals):
    """(residuals, times) of the ranges against the trajectory of the robot that measured
    each (one robot: ``best``); ``residuals`` is ``rosam.metrics.range_residuals``."""
    if not run.robots:
        res = residuals(best, best_est, ranges)
        return res, _times(best, best_est, ranges)
    parts, times = [], []
    for r, rr in run.robots.items():
        traj = rr.refined if rr.refined is not None and len(rr.refined) else rr.final
        if traj is None or not len(traj):
            continue
        mine = [e for e in ranges if e.robot == r]
        est = rr.estimate if rr.estimate is not None else best_est  # its own map (one copy per robot)
        parts.append(residuals(traj, est, mine))
        times.append(_times(traj, est, mine))
    if not parts:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(parts), np.concatenate(times)


def _times(traj, estimate, ranges) -> np.ndarray:
    """Times of the ranges ``range_residuals`` scores, in its order (same filter)."""
    if estimate is None or not estimate.anchors or len(traj) == 0:
        return np.zeros(0)
    return np.array([r.t for r in ranges if r.anchor in estimate.anchors and traj.t[0] <= r.t <= traj.t[-1]])
