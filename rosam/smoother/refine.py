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

import gtsam
import numpy as np

from .alternation import alternating_refine, range_arrays
from .graph import (LM_ABSOLUTE_TOL, LM_RELATIVE_TOL, L, X, WorkBudget, adopt, full_graph, levenberg_marquardt,
                    linearised, motion_graph)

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


def solve_by_alternation(cfg, track, log, anchors, hold, noise, start: gtsam.Values, deadline, budget,
                         n_kf: int | None = None):
    """The log's batch by alternation from ``start`` (its keyframes, anchors and calibration
    C keys): (values with the C keys, graph of the last solve, calibration covariances, outer
    iterations), or None when the calibration left its domain. The start-up batch's solve
    too: no Python factor in it (``n_kf``: the keyframes in its log, the track having grown)."""
    n_kf = len(track) if n_kf is None else n_kf
    ckeys = list(anchors.calib)
    R = range_arrays(log.all_ranges(), anchors, {ck: m for m, ck in enumerate(ckeys)})
    v = gtsam.Values()
    for i in range(n_kf):
        v.insert(X(i), start.atPose2(X(i)))
    for j in anchors.index.values():
        v.insert(L(j), start.atPoint2(L(j)))
    n_anchors = len(anchors.index)

    def read_state(values):
        A = np.zeros((n_anchors, 2))
        for j in anchors.index.values():
            A[j] = values.atPoint2(L(j))
        return gtsam.utilities.extractPose2(values), A

    calib0 = np.array([start.atVector(ck) for ck in ckeys], dtype=float).reshape(-1, 2).copy()
    r = cfg.range
    result, graph, calib, covs, n_outer = alternating_refine(
        NativeMotion(track, log, anchors), v, R, calib0, read_state, noise, r.robust_kernel, r.robust_k,
        np.array([1.0, 0.0]), hold.cov() if hold.held else anchors.calib_prior_cov(),
        calibrate=r.calibrate and not hold.held, max_outer=cfg.refine.max_outer,
        max_iterations=cfg.refine.max_iterations, deadline=deadline, budget=budget)
    if not (np.all(np.isfinite(calib)) and np.all(calib[:, 0] > 0)):
        return None
    for ck, c in zip(ckeys, calib):
        result.insert(ck, np.asarray(c, dtype=float))
    return result, graph, covs, n_outer


def _alternating(cfg, track, log, anchors, hold, stats, solver_errors, on_error, noise, full, before, deadline,
                 budget) -> None:
    solved = solve_by_alternation(cfg, track, log, anchors, hold, noise, before, deadline, budget)
    _budget_stats(stats, cfg, budget, deadline)
    if solved is None:
        return
    result, graph, covs, n_outer = solved
    stats.extra["refine_outer_iterations"] = n_outer
    n_kf = len(track)
    if not _cost_improved(full, before, result, stats, motion_graph(track, log, anchors), len(log.all_ranges())) \
            or not adopt(result, 0, n_kf, track, anchors):
        return
    for ck, cc in zip(anchors.calib, covs):
        anchors.calib_cov[ck] = cc
    try:  # anchors' marginals given the calibration (its own covariance is apart)
        marg = gtsam.Marginals(graph, result)
        for a, j in anchors.index.items():
            anchors.cov[a] = marg.marginalCovariance(L(j))
    except solver_errors as e:
        on_error(e, solver=True)
    anchors.publish()
