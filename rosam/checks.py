"""Checks on a finished run that no single metric shows: what would otherwise degrade silently.

Each check adds its figures to the estimator's metrics.json entry and returns a one-line
warning for the console (also in metrics.json's ``warnings`` and report.md): internal errors
(an estimator's exception), solver errors it survived, stalls (one process() call far longer
than the rest, which a p99 hides), trajectories too short to score, ranges given but none used,
ground truth on another clock than the estimates, a start pose the known anchors refute, anchors further from the truth than their
own covariance admits, and robots or robot-to-robot ranges an estimator left out. ``clean_truth`` runs before the pass: a source's ground truth with
non-finite poses or times going back is cut to its usable rows.
"""
from __future__ import annotations

import math

import numpy as np

from rosam.metrics import MIN_POSES as MIN_SCORED_POSES  # no ATE below this


def run_warnings(result, metrics: dict, config) -> list[str]:
    warnings: list[str] = []
    for name, run in result.runs.items():
        m = metrics["estimators"][name]
        warnings += _internal_errors(name, run, m)
        warnings += _solver_errors(name, m)
        warnings += _start_contradicted(name, m)
        warnings += _refine_refused(name, m)
        warnings += _stalls(name, run, m, config.run.stall_s)
        warnings += _short_trajectories(name, run, result)
        warnings += _no_ranges_used(name, run, m, result)
        warnings += _truth_elsewhere(name, run, result, config.run.min_truth_overlap)
        warnings += _overconfident_anchors(name, m, config.run.anchor_overconfidence_sigmas)
        warnings += _robots_left_out(name, m)
    return warnings


def _robots_left_out(name: str, m: dict) -> list[str]:
    """Several robots: robot-to-robot ranges an estimator could not use, and robots it
    could not place in the frame (their events were not used)."""
    st = m.get("stats") or {}
    out = []
    dropped = int(st.get("robot_ranges_dropped") or 0)
    if dropped:
        out.append(f"{name} estimates each robot alone: {dropped} robot-to-robot range(s) were not used")
    waiting = int(st.get("inter_robot_ranges_waiting") or 0)
    if waiting:
        out.append(f"{name}: {waiting} robot-to-robot range(s) came while one of their robots was not in the "
                   "estimate (not placed yet, or never seen) and were left out")
    unplaced = int(st.get("events_unplaced") or 0)
    if unplaced:
        out.append(f"{name}: {unplaced} event(s) of robots that could not be placed in the frame (no stated "
                   "start pose and fewer than 3 known anchors) were not used")
    return out


def clean_truth(meta) -> str | None:
    """Drop the ground-truth rows that cannot be scored against (a NaN pose made the final
    alignment's SVD fail after the whole run) and anchors with non-finite positions; the
    warning saying what was dropped, or None."""
    from rosam.core.source import GroundTruth
    from rosam.core.trajectory import Trajectory

    gt = meta.ground_truth
    if gt is None:
        return None
    t, poses = np.asarray(gt.trajectory.t, dtype=float), np.asarray(gt.trajectory.poses, dtype=float)
    keep = np.isfinite(t) & np.all(np.isfinite(poses), axis=1)
    # times must increase for interpolation: a row not after every kept row before it goes
    idx = np.flatnonzero(keep)
    if idx.size:
        running = np.maximum.accumulate(t[idx])
        later = np.r_[True, t[idx][1:] > running[:-1]]
        keep[:] = False
        keep[idx[later]] = True
    anchors = {k: v for k, v in gt.anchors.items() if all(math.isfinite(float(c)) for c in v)}
    dropped, bad_anchors = int(len(t) - keep.sum()), len(gt.anchors) - len(anchors)
    if not dropped and not bad_anchors:
        return None
    meta.ground_truth = GroundTruth(Trajectory(t[keep], poses[keep]), anchors, gt.valid_from, dict(gt.robots))
    return (f"ground truth: {dropped} of {len(t)} pose(s) left out (non-finite, or time not increasing)"
            + (f", {bad_anchors} anchor(s) with a non-finite position" if bad_anchors else "")
            + "; metrics use the rest")


def _no_ranges_used(name: str, run, m: dict, result) -> list[str]:
    """Ranges in the stream but none used: every one rejected (a stated sigma of 1e-6 m made
    each an outlier), and the run looked clean."""
    used, n = m.get("ranges_used"), len(result.ranges)
    if used != 0 or n == 0 or not getattr(run.estimator, "uses_ranges", True):
        return []
    return [f"{name}: used none of the {n} ranges in the stream (rejected {m.get('ranges_rejected')}); "
            "no range informed its estimate"]


def _truth_elsewhere(name: str, run, result, min_overlap: float) -> list[str]:
    """Ground truth that covers little of the estimate's time span: another clock (+1000 s
    gave ATE null, silently) or another part of the run; the ATE then scores the overlap only."""
    gt = result.source.meta.ground_truth
    traj = run.online.trajectory()
    if gt is None or len(gt.trajectory) < 2 or len(traj) < 2:
        return []
    t0, t1 = float(traj.t[0]), float(traj.t[-1])
    g0, g1 = float(gt.trajectory.t[0]), float(gt.trajectory.t[-1])
    span = t1 - t0
    overlap = max(0.0, min(t1, g1) - max(t0, g0))
    if span <= 0 or overlap >= min_overlap * span:
        return []
    return [f"{name}: ground truth covers t = {g0:.3f}..{g1:.3f} s, the estimate t = {t0:.3f}..{t1:.3f} s "
            f"({100 * overlap / span:.0f} % overlap; run.min_truth_overlap = {min_overlap:g}): another clock? "
            + ("no ATE" if overlap == 0 else "ATE scores the overlap only")]


def _internal_errors(name: str, run, m: dict) -> list[str]:
    """The runner's count (exceptions that escaped) plus the estimator's own (caught inside)."""
    stats = m.get("stats") or {}
    own = int(stats.get("internal_errors") or 0)
    messages = list(run.error_messages) + list(stats.get("error_messages") or [])
    m["internal_errors"] = run.internal_errors + own
    m["error_messages"] = messages[:12]
    if not m["internal_errors"]:
        return []
    return [f"{name}: {m['internal_errors']} internal error(s), results may be degraded: "
            + "; ".join(messages[:2])]


def _solver_errors(name: str, m: dict) -> list[str]:
    """Errors the solver raised and the estimator survived (it went on from its last good
    estimate, or kept what it had): never silent, since each one may have cost accuracy."""
    stats = m.get("stats") or {}
    n = int(stats.get("solver_errors") or 0)
    m["solver_errors"] = n
    if not n:
        return []
    recoveries = int(stats.get("solver_recoveries") or 0)
    messages = list(stats.get("solver_error_messages") or [])
    return [f"{name}: {n} solver error(s) ({recoveries} window recovery(ies)); it went on from its last "
            "good estimate: " + "; ".join(messages[:2])]


def _start_contradicted(name: str, m: dict) -> list[str]:
    """A stated start pose the known anchors' ranges refuted: the estimator took the anchors'
    start (the smoother keeps the stated one as a weak prior, the EKF restarts without it);
    the user's pose is probably wrong."""
    c = (m.get("stats") or {}).get("start_pose_contradicted")
    if not c:
        return []
    return [f"{name}: the start pose contradicts the known anchors (heading {c['turn_deg']:+.0f} deg, "
            f"{c['turn_sigmas']:.0f} sigma; position {c['shift_m']:.2f} m, {c['shift_sigmas']:.0f} sigma): "
            "the anchors' start was taken instead and they fix the frame"]


def _refine_refused(name: str, m: dict) -> list[str]:
    """The final batch was not adopted (its cost or a group's residuals were worse than the
    window's): the refined trajectory is the final one, and the user is told why."""
    why = str((m.get("stats") or {}).get("refine") or "")
    if not why.startswith("kept the smoother's estimate"):
        return []
    return [f"{name}: the refined trajectory is the window's final one; refine {why}"]


def _stalls(name: str, run, m: dict, stall_s: float) -> list[str]:
    lat = np.frombuffer(run.latencies_s, dtype=float) if len(run.latencies_s) else np.zeros(0)
    slow = lat[lat > stall_s]
    m["stalls"] = int(slow.size)
    if not slow.size:
        return []
    worst = int(np.argmax(lat))
    return [f"{name}: {slow.size} process() call(s) over run.stall_s = {stall_s:g} s, the longest "
            f"{lat[worst]:.2f} s at event {worst + 1} (p99 {m['latency_ms']['p99']:.2f} ms hides it); "
            "not real-time capable there"]


def _short_trajectories(name: str, run, result) -> list[str]:
    out = []
    n_final = 0 if run.final is None else len(run.final)
    n_online = len(run.online)
    if n_final < MIN_SCORED_POSES and n_online >= MIN_SCORED_POSES:
        out.append(f"{name}: final trajectory has {n_final} pose(s) against {n_online} online "
                   "(no odometry in the stream?); it is not scored")
    elif max(n_final, n_online) < MIN_SCORED_POSES and result.n_events:
        out.append(f"{name}: {max(n_final, n_online)} pose(s) estimated from {result.n_events} events "
                   "(no odometry in the stream?); nothing to score")
    return out


def _overconfident_anchors(name: str, m: dict, limit: float) -> list[str]:
    """With ground truth: anchors further off than ``limit`` of their own largest sigma."""
    flagged = {}
    for aid, err in (m.get("anchor_error_m") or {}).items():
        cov = ((m.get("anchors") or {}).get(aid) or {}).get("cov")
        if cov is None or err is None:
            continue
        c = np.asarray(cov, dtype=float)
        if not np.all(np.isfinite(c)):
            continue
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (c + c.T)).max()), 0.0))
        if sigma > 0 and err / sigma > limit:
            flagged[aid] = (err, sigma)
    m["anchors_overconfident"] = sorted(flagged)
    if not flagged:
        return []
    worst = max(flagged, key=lambda a: flagged[a][0] / flagged[a][1])
    e, s = flagged[worst]
    return [f"{name}: {len(flagged)} anchor(s) further from the truth than {limit:g} of their own sigmas "
            f"(anchor {worst}: {e:.2f} m off, claims sigma {s:.2f} m = {e / s:.0f} sigma): their "
            "covariance is over-confident"]
