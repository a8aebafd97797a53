"""Accuracy and cost metrics. Pure numpy; no files, no plots.

ATE: position RMSE after an alignment (``rosam.alignment``; by default rigid 2-D, Umeyama /
Horn, rotation and translation, no scale) of the estimate onto ground truth interpolated at
the estimate's times. Anchor error uses the alignment found for the trajectory, so a map that
is right but rotated counts as right (ranges cannot observe a global rotation), while a wrong
map does not. RPE (``rosam.rpe``), NEES (``rosam.consistency``) and the time offset between
estimate and truth (``rosam.alignment.time_offset``) are added to each entry here.
"""
from __future__ import annotations

import math

import numpy as np

from rosam.alignment import Rigid2D, align_rigid_2d, time_offset  # noqa: F401 - align_rigid_2d re-exported
from rosam.alignment import align as fit_alignment
from rosam.consistency import anchor_nees, pose_nees
from rosam.core.estimator import Estimate, RangeCalibration
from rosam.core.events import RangeEvent
from rosam.core.source import GroundTruth
from rosam.core.trajectory import Trajectory
from rosam.rpe import rpe


def rmse(err_xy) -> float:
    e = np.asarray(err_xy, dtype=float)
    if e.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def _paired(traj: Trajectory, gt: GroundTruth):
    """Estimate positions and GT interpolated at the estimate's times, inside GT's span."""
    keep = gt.scored(traj.t)
    return traj.xy[keep], gt.trajectory.positions_at(traj.t[keep]), traj.t[keep]


MIN_POSES = 3  # a rigid fit of one or two poses is exact: dead reckoning without odometry scored 0.000


def ate(traj: Trajectory, gt: GroundTruth, align: bool | str = True, n: int = 10) -> tuple[float, Rigid2D]:
    """(ATE in metres, the alignment used). ``align``: True for SE(2) (``se2``), False for none,
    or any of ``rosam.alignment.ALIGNMENTS`` (``n``: the poses ``first_n`` fits). NaN when the
    two do not overlap in time, or, when fitting, fewer than MIN_POSES poses overlap."""
    method = ("se2" if align else "none") if isinstance(align, bool) else align
    keep = gt.scored(traj.t)
    est, t = traj.poses[keep], traj.t[keep]
    if len(est) < (MIN_POSES if method in ("se2", "sim2", "first_n") else 1):
        return float("nan"), Rigid2D.identity()
    ref_xy = gt.trajectory.positions_at(t)
    ref = gt.trajectory.poses_at(t) if method == "origin" else ref_xy
    T = fit_alignment(est, ref, method, n)
    return rmse(T.apply(est[:, :2]) - ref_xy), T


def position_errors(traj: Trajectory, gt: GroundTruth, T: Rigid2D) -> tuple[np.ndarray, np.ndarray]:
    """(times, per-pose aligned position error) for error-over-time plots."""
    est, ref, t = _paired(traj, gt)
    return t, np.linalg.norm(T.apply(est) - ref, axis=1) if len(est) else np.zeros(0)


def anchor_errors(anchors: dict, gt: GroundTruth, T: Rigid2D) -> dict[str, float]:
    out = {}
    for aid, a in sorted(anchors.items()):
        if aid in gt.anchors:
            out[aid] = float(np.linalg.norm(T.apply(np.asarray(a.xy, dtype=float)[None])[0] - gt.anchors[aid]))
    return out


def endpoint_error(traj: Trajectory, gt: GroundTruth, T: Rigid2D) -> float:
    """Aligned error of the last pose: the seed's loop-closure error when the run ends where
    it started."""
    est, ref, _ = _paired(traj, gt)
    if len(est) == 0:
        return float("nan")
    return float(np.linalg.norm(T.apply(est[-1:])[0] - ref[-1]))


def range_residuals(traj: Trajectory, estimate: Estimate | None, ranges: list[RangeEvent]) -> np.ndarray:
    """z - (scale * |p(t) - a| + offset) for every range to an estimated anchor, over the final
    trajectory interpolated at the range's time. Should centre on 0 (seed indicator 1)."""
    if estimate is None or not estimate.anchors or len(traj) == 0 or not ranges:
        return np.zeros(0)
    cal = estimate.calibration or RangeCalibration()
    rows = [(r.t, r.range, r.anchor) for r in ranges
            if r.anchor in estimate.anchors and traj.t[0] <= r.t <= traj.t[-1]]
    if not rows:
        return np.zeros(0)
    t = np.array([r[0] for r in rows])
    z = np.array([r[1] for r in rows])
    p = traj.positions_at(t)
    a = np.array([estimate.anchors[r[2]].xy for r in rows], dtype=float)
    scale = np.array([cal.of(r[2])[0] for r in rows])
    offset = np.array([cal.of(r[2])[1] for r in rows])
    return z - (scale * np.linalg.norm(p - a, axis=1) + offset)


def latency_ms(latencies_s) -> dict[str, float | None]:
    if len(latencies_s) == 0:
        return {"p50": None, "p99": None, "max": None}
    ms = np.asarray(latencies_s, dtype=float) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}


def _num(x):
    """JSON-friendly: NaN and inf become None (null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def estimator_metrics(run, result, evaluation=None) -> dict:
    """The metrics.json entry for one estimator run (``rosam.runner.EstimatorRun``);
    ``evaluation``: the ``[evaluation]`` settings (``rosam.config.EvalConfig``), defaults if None."""
    if evaluation is None:
        from rosam.config import EvalConfig  # here: rosam.config imports every estimator's config
        evaluation = EvalConfig()
    how = dict(align=evaluation.align, n=evaluation.align_n)
    gt = result.source.meta.ground_truth
    est = run.final_estimate
    final = run.final if run.final is not None else Trajectory.empty()
    online = run.online.trajectory()
    best = run.refined if run.refined is not None else final
    best_est = run.refined_estimate if run.refined is not None else est
    from rosam.metrics_robots import robot_residuals
    res, _ = robot_residuals(run, best, best_est, result.ranges, range_residuals)
    stats = run.estimator.stats.as_dict()
    m = {
        "ate_online_m": None, "ate_final_m": None, "ate_refined_m": None, "ate_unaligned_m": None,
        "anchor_rmse_m": None, "anchor_error_m": {}, "endpoint_error_m": None,
        "range_residual_mean_m": _num(res.mean()) if res.size else None,
        "range_residual_std_m": _num(res.std()) if res.size else None,
        "ranges_used": stats.get("ranges_used"),
        "ranges_rejected": stats.get("ranges_rejected"),
        "events_dropped": stats.get("events_dropped"),
        "solver_recoveries": stats.get("solver_recoveries"),
        "latency_ms": latency_ms(run.latencies_s),
        "wall_s": _num(run.wall_s),
        "realtime_factor": _num(result.duration_s / run.wall_s) if run.wall_s > 0 else None,
        "refine_s": _num(run.refine_s),
        "calibration": best_est.calibration.as_dict() if best_est is not None else None,
        "anchors": {a: {"x": float(v.xy[0]), "y": float(v.xy[1]),
                        "cov": None if v.cov is None else np.asarray(v.cov).tolist()}
                    for a, v in (best_est.anchors.items() if best_est else [])},
        "alignment": None, "rpe_distance": None, "rpe_time": None,
        "time_offset_s": None, "time_offset_ate_m": None, "pose_nees": None, "anchor_nees": None,
        "stats": stats,
    }
    if gt is None or (len(gt.trajectory) == 0 and not gt.robots):
        return m
    if len(gt.trajectory) == 0:  # several robots, each with its own truth only
        if run.robots:
            _add_robots(m, run, result, how, best_est)
        return m
    a_online, T_online = ate(online, gt, **how) if len(online) else (float("nan"), Rigid2D.identity())
    a_final, T = ate(final, gt, **how) if len(final) else (float("nan"), Rigid2D.identity())
    a_unal, _ = ate(final, gt, align=False) if len(final) else (float("nan"), None)
    m.update(ate_online_m=_num(a_online), ate_final_m=_num(a_final), ate_unaligned_m=_num(a_unal))
    if run.refined is not None and len(run.refined):
        a_ref, T = ate(run.refined, gt, **how)
        m["ate_refined_m"] = _num(a_ref)
    m["endpoint_error_m"] = _num(endpoint_error(best, gt, T))
    if best_est is not None and best_est.anchors and gt.anchors:
        errs = anchor_errors(best_est.anchors, gt, T)
        m["anchor_error_m"] = errs
        m["anchor_rmse_m"] = _num(math.sqrt(np.mean(np.square(list(errs.values()))))) if errs else None
        m["anchor_nees"] = anchor_nees(best_est.anchors, gt, T)
    m.update(_trajectory_figures(best, gt, T, evaluation))
    if len(online):
        m["pose_nees"] = pose_nees(online, run.online_covariances(), gt, T_online)
    if run.robots:
        _add_robots(m, run, result, how, best_est)
    return m


def _add_robots(m: dict, run, result, how: dict, best_est) -> None:
    """Several robots: each robot's figures under ``robots``; the top-level ATEs become those
    of all robots together under one alignment (the anchors scored under it too)."""
    from rosam.metrics_robots import robots_metrics

    m["robots"], joint = robots_metrics(run, result, how, ate)
    gt = result.source.meta.ground_truth
    if gt is None or not gt.robots:
        return  # no per-robot truth: the first robot's figures stand
    m.update(ate_online_m=joint["ate_online_m"], ate_final_m=joint["ate_final_m"],
             ate_refined_m=joint["ate_refined_m"], ate_over="all robots, one alignment")
    T = joint.get("T")
    if T is not None and best_est is not None and best_est.anchors and gt.anchors:
        errs = anchor_errors(best_est.anchors, gt, T)
        m["anchor_error_m"] = errs
        m["anchor_rmse_m"] = _num(math.sqrt(np.mean(np.square(list(errs.values()))))) if errs else None


def _trajectory_figures(best: Trajectory, gt: GroundTruth, T: Rigid2D, evaluation) -> dict:
    """The alignment the scores used, RPE per distance and per time, and the time offset of
    the best (refined, else final) trajectory against the truth."""
    if len(best) == 0:
        return {}
    out = {"alignment": T.as_dict(),
           "rpe_distance": rpe(best, gt, evaluation.rpe_delta_m, "m"),
           "rpe_time": rpe(best, gt, evaluation.rpe_delta_s, "s")}
    if evaluation.time_offset_max_s > 0:
        dt, at = time_offset(best.t, best.xy, gt, evaluation.time_offset_max_s, evaluation.time_offset_step_s)
        out.update(time_offset_s=_num(dt), time_offset_ate_m=_num(at))
    return out


def run_metrics(result, evaluation=None) -> dict:
    """The whole metrics.json document for a run (``evaluation``: see ``estimator_metrics``)."""
    return {
        "source": result.source.meta.name,
        "duration_s": float(result.duration_s),
        "events": result.n_events,
        "input_problems": result.source.problems.as_dict(),
        "estimators": {name: estimator_metrics(run, result, evaluation) for name, run in result.runs.items()},
    }
