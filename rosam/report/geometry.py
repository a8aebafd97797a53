"""The frame a report draws in: each estimator's path and map carried onto ground truth by
the very rigid alignment its ATE used, anchors' covariances rotated with them."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rosam.core.estimator import Estimate
from rosam.core.trajectory import Trajectory
from rosam.metrics import Rigid2D, ate, position_errors, range_residuals
from rosam.metrics_robots import robot_residuals
from rosam.report.palette import estimator_color
from rosam.rpe import rpe_series


@dataclass
class AlignedAnchor:
    id: str
    xy: np.ndarray  # (2,) in the drawing frame
    cov: np.ndarray | None  # (2, 2) rotated into the drawing frame


@dataclass
class EstimatorView:
    """One estimator, ready to draw: everything already in the drawing frame."""

    name: str
    color: str
    label: str  # which trajectory is "best": "final" or "refined"
    T: Rigid2D
    best: Trajectory  # refined when there is one, else final (what the metrics score)
    online: Trajectory
    anchors: list[AlignedAnchor] = field(default_factory=list)
    error_t: np.ndarray | None = None  # seconds since the first event
    error: np.ndarray | None = None
    online_error_t: np.ndarray | None = None
    online_error: np.ndarray | None = None
    residual_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rpe_t: np.ndarray | None = None  # start of each RPE pair, seconds since the first event
    rpe: np.ndarray | None = None  # translational RPE of each pair (m)
    rpe_delta: str = ""  # "10 m": the stretch each pair spans
    # several robots: each robot's best path in the drawing frame (one alignment for all)
    robot_paths: dict = field(default_factory=dict)

    @property
    def online_is_best(self) -> bool:
        """A filter's final trajectory is its online one: then one error curve says it all."""
        return len(self.online) == len(self.best) and bool(np.array_equal(self.online.poses, self.best.poses))

    def aligned(self, traj: Trajectory) -> np.ndarray:
        return self.T.apply(traj.xy) if len(traj) else np.zeros((0, 2))


def truth_path(gt) -> np.ndarray:
    """Ground-truth positions from ``valid_from`` on: what the metrics score against."""
    g = gt.trajectory
    return g.xy if gt.valid_from is None else g.xy[g.t >= gt.valid_from]


def rotate_cov(T: Rigid2D, cov) -> np.ndarray | None:
    if cov is None:
        return None
    c = np.asarray(cov, dtype=float)
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        return None
    return T.R @ c @ T.R.T


def ellipse_points(xy, cov, nsigma: float = 2.0, n: int = 48) -> np.ndarray | None:
    """A closed polyline (n+1, 2) of the ``nsigma`` ellipse of a 2-D Gaussian; None when the
    covariance is missing or not positive semi-definite."""
    if cov is None:
        return None
    cov = np.asarray(cov, dtype=float)
    if not np.all(np.isfinite(cov)):
        return None
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    # Round-off can leave a semi-definite covariance a hair below zero: that is a flat
    # ellipse, not an invalid one.
    if vals.min() < -1e-12 * max(float(np.abs(vals).max()), 1e-300):
        return None
    vals = np.clip(vals, 0.0, None)
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    circle = np.column_stack([np.cos(a), np.sin(a)])
    return np.asarray(xy, dtype=float) + nsigma * (circle * np.sqrt(vals)) @ vecs.T


def _aligned_anchors(estimate: Estimate | None, T: Rigid2D) -> list[AlignedAnchor]:
    if estimate is None:
        return []
    return [AlignedAnchor(aid, T.apply(np.asarray(a.xy, dtype=float)[None])[0], rotate_cov(T, a.cov))
            for aid, a in sorted(estimate.anchors.items())]


def estimator_view(name: str, run, result, color: str, evaluation=None) -> EstimatorView:
    gt = result.source.meta.ground_truth
    refined = run.refined is not None and len(run.refined) > 0
    best = run.refined if refined else (run.final if run.final is not None else Trajectory.empty())
    best_est = run.refined_estimate if refined else run.final_estimate
    online = run.online.trajectory()
    t0 = result.first_t or 0.0
    v = EstimatorView(name, color, "refined" if refined else "final", Rigid2D.identity(), best, online)
    how = {} if evaluation is None else dict(align=evaluation.align, n=evaluation.align_n)
    if gt is not None and len(gt.trajectory) and len(best):
        _, v.T = ate(best, gt, **how)
        t, e = position_errors(best, gt, v.T)
        v.error_t, v.error = t - t0, e
        delta = 10.0 if evaluation is None else evaluation.rpe_delta_m
        t, e = rpe_series(best, gt, delta, "m")
        v.rpe_t, v.rpe, v.rpe_delta = t - t0, e, f"{delta:g} m"
        if len(online):
            _, T_on = ate(online, gt, **how)
            t, e = position_errors(online, gt, T_on)
            v.online_error_t, v.online_error = t - t0, e
    if run.robots:
        _robot_paths(v, run, gt, how, t0)
    v.anchors = _aligned_anchors(best_est, v.T)
    v.residuals, t = robot_residuals(run, best, best_est, result.ranges, range_residuals)
    v.residual_t = t - t0
    return v


def _robot_paths(v: EstimatorView, run, gt, how: dict, t0: float) -> None:
    """Several robots: each one's best path, all carried by the one alignment the joint ATE
    used (their placement relative to each other is part of what is drawn)."""
    from rosam.metrics_robots import _method, joint_ate, robot_truth

    best = {r: (rr.refined if rr.refined is not None and len(rr.refined) else rr.final) for r, rr in run.robots.items()}
    truths = {r: robot_truth(gt, r) for r in run.robots}
    if any(t is not None for t in truths.values()):
        a, T = joint_ate(best, truths, *_method(how))
        if np.isfinite(a):
            v.T = T
            v.error_t, v.error = _errors(best, truths, T, t0)
        online = {r: rr.online.trajectory() for r, rr in run.robots.items()}
        a, T_on = joint_ate(online, truths, *_method(how))
        if np.isfinite(a):
            v.online_error_t, v.online_error = _errors(online, truths, T_on, t0)
    v.robot_paths = {r: v.aligned(t) for r, t in best.items() if t is not None and len(t)}


def _errors(trajs: dict, truths: dict, T: Rigid2D, t0: float):
    """Every robot's aligned position errors, in time order (one curve for all robots)."""
    parts = [position_errors(traj, truths[r], T) for r, traj in trajs.items()
             if traj is not None and len(traj) and truths.get(r) is not None]
    if not parts:
        return None, None
    t = np.concatenate([p[0] for p in parts])
    e = np.concatenate([p[1] for p in parts])
    order = np.argsort(t, kind="stable")
    return t[order] - t0, e[order]


def estimator_views(result, evaluation=None) -> list[EstimatorView]:
    """Every estimator's view; ``evaluation`` (``[evaluation]`` settings): the alignment and
    RPE stretch the metrics used, so the picture shows what the table scores."""
    names = list(result.runs)
    return [estimator_view(name, run, result, estimator_color(name, names), evaluation)
            for name, run in result.runs.items()]
