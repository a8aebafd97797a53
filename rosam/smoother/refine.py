"""The final batch refinement, solved fast: native range factors on calibrated ranges,
alternated with a closed-form update of the range calibration.

The calibrated range cost of one range is rho((s * d + b - z) / sigma), d the sensor-anchor
distance, (s, b) the range scale and offset. For fixed (s, b) that is exactly
rho((d - (z - b) / s) / (sigma / s)): gtsam's native RangeFactorWithTransform2D on the
pre-corrected range (z - b) / s with noise sigma / s, the same cost, evaluated in C++ (a Python
CustomFactor costs a callback per factor per LM iteration: ~20 s on Plaza1's whole log). For
fixed geometry, (s, b) is a weighted linear least squares (one IRLS step of the same robust
kernel, plus the calibration's prior). Alternating the two is block coordinate descent on the
one joint cost, so its fixed point is the joint optimum's stationary point. The offset stays
a variable of the native solve (gtsam's bias-key range factor), only the scale alternates.
``refine_log`` runs either solve on the smoother's parts, within a work budget (factor
linearisations, the same on any machine; a wall-time limit only as an opt-in safety net), and
adopts the result only when the one joint robust cost went down and neither the ranges' nor
the motion's residuals got worse than the window's (never worse than the smoother's own
estimate by its own measure).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from .graph import (LM_ABSOLUTE_TOL, LM_RELATIVE_TOL, L, X, WorkBudget, adopt, elimination_order, full_graph,
                    levenberg_marquardt, linearised, motion_graph)


@dataclass
class RangeArrays:
    """The log's range factors as arrays (one row per range)."""

    k: np.ndarray  # (N,) keyframe index
    offset: np.ndarray  # (N, 2) sensor offset in the keyframe's frame
    z: np.ndarray  # (N,)
    sigma: np.ndarray  # (N,)
    pose_key: np.ndarray  # (N,) gtsam keys
    anchor_key: np.ndarray  # (N,)
    anchor: np.ndarray  # (N,) anchor index (row of the anchors array)
    calib: np.ndarray  # (N,) index into the calibration list


def robust_weights(r: np.ndarray, kernel: str, k: float) -> np.ndarray:
    """IRLS weights w(r) = rho'(r) / r of the kernels gtsam's mEstimators implement."""
    a = np.abs(r)
    kernel = kernel.lower()
    if kernel == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
    if kernel == "cauchy":
        return 1.0 / (1.0 + (r / k) ** 2)
    if kernel == "tukey":
        return np.where(a <= k, (1.0 - (r / k) ** 2) ** 2, 0.0)
    return np.ones_like(r)


def distances(R: RangeArrays, poses: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Sensor-anchor distance of every range (poses (K, 3), anchors (J, 2))."""
    p = poses[R.k]
    a = anchors[R.anchor]
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    sx = p[:, 0] + c * R.offset[:, 0] - s * R.offset[:, 1]
    sy = p[:, 1] + s * R.offset[:, 0] + c * R.offset[:, 1]
    return np.hypot(sx - a[:, 0], sy - a[:, 1])


def calibration_step(d, z, sigma, calib, kernel, k, prior_mean, prior_cov, current):
    """Weighted least squares for each calibration (s, b) given distances. Returns the new
    (M, 2) calibration and each one's (2, 2) covariance (conditional on the geometry)."""
    out, covs = current.copy(), []
    P_inv = np.linalg.inv(prior_cov)
    for m in range(len(current)):
        sel = calib == m
        s0, b0 = current[m]
        w = robust_weights((s0 * d[sel] + b0 - z[sel]) / sigma[sel], kernel, k) / sigma[sel] ** 2
        A = np.column_stack([d[sel], np.ones(int(sel.sum()))])
        H = A.T @ (A * w[:, None]) + P_inv
        g = A.T @ (w * z[sel]) + P_inv @ prior_mean
        try:
            out[m] = np.linalg.solve(H, g)
            covs.append(np.linalg.inv(H))
        except np.linalg.LinAlgError:
            covs.append(prior_cov.copy())
    return out, covs


def bias_key(m: int) -> int:
    return (ord("b") << 56) | m


class NativeMotion:
    """The motion part of the batch without a Python factor (graph.motion_graph's
    ``native``), its constant-velocity factors linearised at the estimate. Called with new
    values, it re-linearises those whose linear model has drifted from their exact cost there
    by more than their share of LM's own tolerance on that cost; ``gap`` is how far they all are from it
    (cost units: chi-square / 2), so a solve that ends with a gap under the tolerance ends at
    the exact cost's optimum. The exact cost is evaluated in numpy, not by the Python
    factors (constant_velocity_factor's error, written out for arrays)."""

    def __init__(self, track, log, anchors):
        self.track, self.log, self.anchors = track, log, anchors
        self._graph: gtsam.NonlinearFactorGraph | None = None
        self._linear: list = []
        self._gaps: tuple | None = None  # (values, exact costs, gaps) of the last gap() asked

    def __call__(self, values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
        if self._graph is None:
            self._graph = motion_graph(self.track, self.log, self.anchors, native=values, linear=self._linear)
            cv = np.array([rec.cv for rec, _, _, _ in self._linear], dtype=float).reshape(-1, 5)
            self._h = cv[:, 0].astype(np.int64)
            self._i = np.array([rec.i for rec, _, _, _ in self._linear], dtype=np.int64)
            self._j = np.array([rec.j for rec, _, _, _ in self._linear], dtype=np.int64)
            self._a0, self._a2, self._sv, self._sth = 1.0 / cv[:, 1], 1.0 / cv[:, 2], cv[:, 3], cv[:, 4]
            return gtsam.NonlinearFactorGraph(self._graph)
        if len(self._linear):
            exact, gaps = self._factor_gaps(values)
            share = (LM_RELATIVE_TOL * float(np.sum(exact)) + LM_ABSOLUTE_TOL) / len(self._linear)
            for n in np.flatnonzero(np.abs(gaps) > share):
                _, f, keys, idx = self._linear[n]
                self._graph.replace(int(idx), linearised(f, keys, values))
            self._gaps = None  # re-made factors have other gaps
        return gtsam.NonlinearFactorGraph(self._graph)

    def _exact(self, values: gtsam.Values) -> np.ndarray:
        P = gtsam.utilities.extractPose2(values)  # X keys first, by index ('x' < 'y')
        ph, pi, pj = P[self._h], P[self._i], P[self._j]
        e = self._a2[:, None] * (pj[:, :2] - pi[:, :2]) - self._a0[:, None] * (pi[:, :2] - ph[:, :2])
        eth = (pj[:, 2] - pi[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        return 0.5 * (np.sum(e * e, axis=1) / self._sv ** 2 + (eth / self._sth) ** 2)

    def _linear_costs(self, values: gtsam.Values) -> np.ndarray:
        g = self._graph
        if g is None:  # not made yet: nothing linearised
            return np.zeros(0)
        return np.fromiter((g.at(int(idx)).error(values) for _, _, _, idx in self._linear),
                           dtype=float, count=len(self._linear))

    def _factor_gaps(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
        """Each factor's exact cost and its gap at ``values``; those of the values ``gap`` was
        last asked about are kept, since the alternation's next solve starts from them."""
        if self._gaps is not None and self._gaps[0] is values:
            return self._gaps[1], self._gaps[2]
        exact = self._exact(values)
        gaps = exact - self._linear_costs(values)
        self._gaps = (values, exact, gaps)
        return exact, gaps

    def gap(self, values: gtsam.Values) -> float:
        return float(np.sum(self._factor_gaps(values)[1])) if len(self._linear) else 0.0


def alternating_refine(base_graph, values: gtsam.Values, R: RangeArrays,
                       calib: np.ndarray, read_state, noise, kernel: str, k: float,
                       prior_mean: np.ndarray, prior_cov: np.ndarray, calibrate: bool = True,
                       max_outer: int = 8, max_iterations: int = 100, tol: float = 1e-5,
                       deadline: float | None = None, budget: WorkBudget | None = None):
    """Solve the batch by alternation. ``base_graph``: every factor but the ranges (no
    calibration variables), or a NativeMotion, which makes it at each solve's start values
    (the alternation then also goes on until its linearised factors agree with their exact
    cost to LM's own relative tolerance); ``values``: poses and anchors; ``read_state(values)`` -> (poses
    (K, 3), anchors (J, 2)); ``noise(sigma)`` -> a robust noise model.

    The offset is strongly coupled to the anchors (a longer range or a farther anchor), so it
    stays in the native solve: ranges divided by the scale, z / s = d + b / s, with gtsam's
    RangeFactorWithTransformBias2D and b / s a variable; only the scale is held per solve
    (odometry fixes the metric scale, so it couples weakly), and (s, b) are then re-fitted
    jointly in closed form. Returns (values (with the bias keys), graph of the last solve,
    calibration (M, 2), calibration covariances, outer iterations). ``budget`` (work, shared
    by every solve of the alternation) or ``deadline`` (time.monotonic()) stops the
    alternation and the LM inside it when reached."""
    covs = [prior_cov.copy() for _ in range(len(calib))]
    graph = base_graph
    n_outer = 0
    M = len(calib)
    hist: list[np.ndarray] = []  # calibration iterates since the last extrapolation
    fallback = None  # (values, calib) to return to when an extrapolation did not pay
    last_cost = math.inf
    hold_off = 0
    relinearised = isinstance(base_graph, NativeMotion)
    order = None
    # each range's keys and sensor offset: the same in every solve (a whole log's worth)
    ends = list(zip(R.pose_key.tolist(), R.anchor_key.tolist(), [bias_key(c) for c in R.calib.tolist()],
                    [gtsam.Pose2(x, y, 0.0) for x, y in R.offset.tolist()]))
    for n_outer in range(1, max_outer + 1):
        graph = base_graph(values) if relinearised else gtsam.NonlinearFactorGraph(base_graph)
        s = calib[R.calib, 0]
        zc = R.z / s
        sc = R.sigma / np.abs(s)
        v = gtsam.Values(values)
        for m in range(M):
            key = bias_key(m)
            if v.exists(key):
                v.update(key, float(calib[m, 1] / calib[m, 0]))
            else:
                v.insert(key, float(calib[m, 1] / calib[m, 0]))
            graph.add(gtsam.PriorFactorDouble(key, float(prior_mean[1] / calib[m, 0]),
                                              gtsam.noiseModel.Isotropic.Sigma(1, float(np.sqrt(prior_cov[1, 1]) / calib[m, 0]))))
        add, factor = graph.add, gtsam.RangeFactorWithTransformBias2D
        for (pk, ak, bk, off), z, sg in zip(ends, zc.tolist(), sc.tolist()):
            add(factor(pk, ak, bk, z, noise(sg), off))
        if order is None:  # every solve of the alternation has the same structure
            order = elimination_order(graph)
        values = levenberg_marquardt(graph, v, max_iterations, deadline, budget, order)
        for m in range(M):
            calib[m, 1] = values.atDouble(bias_key(m)) * calib[m, 0]
        # The joint cost at this solve (the native graph is exactly it for this scale, but
        # for the scale prior and the linearised factors' gap).
        gap = base_graph.gap(values) if relinearised else 0.0
        cost = graph.error(values) + gap + float(np.sum(0.5 * (calib[:, 0] - prior_mean[0]) ** 2 / prior_cov[0, 0]))
        settled = abs(gap) <= LM_RELATIVE_TOL * cost + LM_ABSOLUTE_TOL
        if not calibrate:
            if settled or _out_of_budget(deadline, budget):
                break
            continue
        if fallback is not None:
            if not cost < last_cost:  # the extrapolated scale did not pay: back, go on plainly
                values, calib = fallback
                calib = calib.copy()
                hist, hold_off = [calib.copy()], 3
                fallback = None
                continue
            fallback = None
        last_cost = cost
        poses, anchors = read_state(values)
        d = distances(R, poses, anchors)
        new, covs = calibration_step(d, R.z, R.sigma, R.calib, kernel, k, prior_mean, prior_cov, calib)
        change = float(np.max(np.abs(new - calib))) if len(calib) else 0.0
        calib = new
        if (change < tol and settled) or _out_of_budget(deadline, budget):
            break
        # Block coordinate descent creeps along the scale-geometry valley (the step shrinks
        # by a nearly constant ratio, ~0.95 per outer iteration on a noisy sim): extrapolate
        # the geometric series (Aitken) and keep it only if the next solve's cost is lower.
        hist.append(new.copy())
        hold_off -= 1
        if len(hist) >= 3 and hold_off <= 0 and n_outer < max_outer - 1:
            d1, d2 = (hist[-2] - hist[-3]).ravel(), (hist[-1] - hist[-2]).ravel()
            n1, n2 = float(np.linalg.norm(d1)), float(np.linalg.norm(d2))
            if n1 > 0 and n2 > 0:
                ratio = float(d2 @ d1) / (n1 * n1)
                if 0.0 < ratio < 1.0 and float(d2 @ d1) / (n1 * n2) > 0.9:
                    jump = new + min(ratio / (1.0 - ratio), 30.0) * (hist[-1] - hist[-2])
                    if np.all(np.isfinite(jump)) and np.all(jump[:, 0] > 0):
                        fallback = (gtsam.Values(values), new.copy())
                        calib = jump
                        hist = []
    return values, graph, calib, covs, n_outer


# ---------------------------------------------------------------------------------------------
# the whole-log batch on the smoother's parts

def refine_log(cfg, track, log, anchors, ranges, hold, stats, solver_errors, on_error) -> None:
    """One batch over every factor of the log, from the smoother's estimate; updates keyframes,
    anchors and calibration when the joint robust cost went down. ``on_error(e, solver=True)``
    is told of every solver error met on the way (a marginal refused, say)."""
    # The work budget is what bounds the batch: it stops at the same point on any machine.
    # The wall-time limit (off by default) is a safety net whose stop depends on the machine.
    budget = WorkBudget(cfg.refine.max_linearisations)
    deadline = time.monotonic() + cfg.refine.max_s if cfg.refine.max_s > 0 and math.isfinite(cfg.refine.max_s) else None
    full, before = full_graph(track, log, anchors, ranges, hold)  # the joint cost, to check against
    if cfg.refine.method == "custom":
        result = levenberg_marquardt(full, before, cfg.refine.max_iterations, deadline, budget)
        _budget_stats(stats, cfg, budget, deadline)
        if not (_cost_improved(full, before, result, stats, motion_graph(track, log, anchors), len(log.all_ranges()))
                and adopt(result, 0, len(track), track, anchors)):
            return
        try:
            marg = gtsam.Marginals(full, result)
            for a, j in anchors.index.items():
                anchors.cov[a] = marg.marginalCovariance(L(j))
            for ck in anchors.calib:
                anchors.calib_cov[ck] = marg.marginalCovariance(ck)
        except solver_errors as e:
            on_error(e, solver=True)
        anchors.publish()
        return
    _alternating(cfg, track, log, anchors, hold, stats, solver_errors, on_error, ranges.noise, full, before,
                 deadline, budget)


def _out_of_budget(deadline: float | None, budget: WorkBudget | None) -> bool:
    return (budget is not None and budget.spent) or (deadline is not None and time.monotonic() >= deadline)


def _budget_stats(stats, cfg, budget: WorkBudget, deadline: float | None) -> None:
    """What the batch spent (to size the budget against real logs) and whether a limit cut it
    short: ``refine_out_of_work`` (deterministic), ``refine_timed_out`` (machine-dependent)."""
    stats.extra["refine_linearisations"] = int(cfg.refine.max_linearisations - budget.left)
    if budget.spent:
        stats.extra["refine_out_of_work"] = True
    if deadline is not None and time.monotonic() >= deadline:
        stats.extra["refine_timed_out"] = True


def _cost_improved(graph, before: gtsam.Values, after: gtsam.Values, stats, motion, n_ranges: int) -> bool:
    """Is the batch consistent enough to replace the window's estimate: the joint cost lower,
    and neither group's residuals (the ranges', the motion's) worse than the window's beyond
    the spread of their own cost (half a chi-square: sd sqrt(dof / 2)). Otherwise the window's
    estimate is kept and ``stats.extra["refine"]`` says why."""
    e0, e1 = graph.error(before), graph.error(after)
    m0, m1 = motion.error(before), motion.error(after)
    stats.extra["refine_cost"] = [float(e0), float(e1)]
    stats.extra["refine_motion_cost"] = [float(m0), float(m1)]
    r0, r1 = e0 - m0, e1 - m1
    stats.extra["refine_range_cost"] = [float(r0), float(r1)]
    why = None
    if not (math.isfinite(e1) and e1 <= e0):
        why = f"batch cost {e0:.6g} -> {e1:.6g}"
    elif r1 > r0 + math.sqrt(max(n_ranges, 1) / 2.0):
        why = f"its range residuals are worse than the window's: range cost {r0:.6g} -> {r1:.6g}"
    elif m1 > m0 + math.sqrt(max(3 * (motion.size() or 1), 1) / 2.0):
        why = f"its motion residuals are worse than the window's: motion cost {m0:.6g} -> {m1:.6g}"
    if why is None:
        return True
    stats.extra["refine"] = "kept the smoother's estimate: " + why
    return False


def range_arrays(recs, anchors, cindex) -> RangeArrays:
    n = len(recs)
    idx = anchors.index
    return RangeArrays(
        k=np.fromiter((r.k for r in recs), dtype=np.int64, count=n),
        offset=np.array([r.offset for r in recs], dtype=float).reshape(-1, 2),
        z=np.fromiter((r.z for r in recs), dtype=float, count=n),
        sigma=np.fromiter((r.sigma for r in recs), dtype=float, count=n),
        pose_key=np.fromiter((X(r.k) for r in recs), dtype=np.int64, count=n),
        anchor_key=np.fromiter((L(idx[r.anchor]) for r in recs), dtype=np.int64, count=n),
        anchor=np.fromiter((idx[r.anchor] for r in recs), dtype=np.int64, count=n),
        calib=np.fromiter((cindex[anchors.key(r.anchor)] for r in recs), dtype=np.int64, count=n))


def _alternating(cfg, track, log, anchors, hold, stats, solver_errors, on_error, noise, full, before, deadline,
                 budget) -> None:
    n_kf = len(track)
    ckeys = list(anchors.calib)
    R = range_arrays(log.all_ranges(), anchors, {ck: m for m, ck in enumerate(ckeys)})
    v = gtsam.Values()
    for i in range(n_kf):
        v.insert(X(i), gtsam.Pose2(*track.kf_pose[i]))
    for a, j in anchors.index.items():
        v.insert(L(j), anchors.xy[a])
    n_anchors = len(anchors.index)

    def read_state(values):
        A = np.zeros((n_anchors, 2))
        for j in anchors.index.values():
            A[j] = values.atPoint2(L(j))
        return gtsam.utilities.extractPose2(values), A

    calib0 = np.array([anchors.calib[ck] for ck in ckeys], dtype=float).reshape(-1, 2).copy()
    r = cfg.range
    result, graph, calib, covs, n_outer = alternating_refine(
        NativeMotion(track, log, anchors), v, R, calib0, read_state, noise, r.robust_kernel, r.robust_k,
        np.array([1.0, 0.0]), hold.cov() if hold.held else anchors.calib_prior_cov(),
        calibrate=r.calibrate and not hold.held, max_outer=cfg.refine.max_outer,
        max_iterations=cfg.refine.max_iterations, deadline=deadline, budget=budget)
    stats.extra["refine_outer_iterations"] = n_outer
    _budget_stats(stats, cfg, budget, deadline)
    if not (np.all(np.isfinite(calib)) and np.all(calib[:, 0] > 0)):
        return
    for ck, c in zip(ckeys, calib):
        result.insert(ck, np.asarray(c, dtype=float))
    if not _cost_improved(full, before, result, stats, motion_graph(track, log, anchors), len(R.z)) or not adopt(result, 0, n_kf, track, anchors):
        return
    for ck, cc in zip(ckeys, covs):
        anchors.calib_cov[ck] = cc
    try:  # anchors' marginals given the calibration (its own covariance is apart)
        marg = gtsam.Marginals(graph, result)
        for a, j in anchors.index.items():
            anchors.cov[a] = marg.marginalCovariance(L(j))
    except solver_errors as e:
        on_error(e, solver=True)
    anchors.publish()
