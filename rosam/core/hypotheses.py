"""Multilateration with every plausible answer kept: all distinct local minima of the robust
range fit of one unknown point (an anchor, from robot positions and the ranges measured
there), for callers that must not guess between them: the smoother's anchor fits (the
accumulating initialiser, the re-check, the start-up batch's restarts). numpy only, built on
the primitives of ``rosam.core.multilateration``.

Why not a random start: range-only cost surfaces have wrong minima (batch LM from random
beacons on Plaza falls into one about one run in three), so an anchor is only added once the
data fix it, with the ambiguity made explicit:

* Candidates: the linear closed form, circle-circle intersections of random well-separated
  pairs (RANSAC-style minimal sets, seeded) and a ring of points on the shortest range's
  circle. Each is scored with a robust cost over all ranges.
* The best distinct candidates, plus their mirror images across the path's main axis, are
  refined together by the vectorised robust Gauss-Newton (IRLS), and the surviving distinct
  minima are polished by the same IRLS run to a tight tolerance.
* Mirror ambiguity: along a straight path the reflection of the anchor across the path fits
  the ranges exactly as well; ``assess`` keeps competitors until a likelihood-ratio test
  says one is clearly better, ``valley_extent`` refuses fits whose covariance hides a long
  cost valley.

Range scale and offset are NOT estimated here: with one anchor they trade off against its
distance unless the robot goes around it, so calibration is left to the smoother (whose first
batch, with calibration variables, removes the radial push of a long ranger).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .multilateration import (LOSSES, MAX_VAR, baseline_m, covariance, irls, linear_solution, mirror,
                              normal_matrix, residuals, robust_cost)

POLISH_ITERATIONS = 50
# The polish stops as scipy.optimize.least_squares (the polish before) did by default: a step
# or a relative cost decrease below 1e-8 (the step in metres, for anchors tens of metres off).
POLISH_STEP_TOL_M = 1e-7
POLISH_COST_TOL = 1e-8


@dataclass
class Hypothesis:
    """One local minimum of the robust multilateration cost."""

    xy: np.ndarray            # (2,) anchor position in the robot positions' frame
    cost: float               # 0.5 * sum rho(residual^2), in m^2 (scipy's convention)
    cov: np.ndarray           # (2, 2) Gauss-Newton covariance over the inliers
    inliers: np.ndarray       # (N,) bool, |residual| <= inlier_k * robust_scale
    rms_residual_m: float     # RMS of the inlier residuals

    @property
    def inlier_fraction(self) -> float:
        return float(self.inliers.mean()) if self.inliers.size else 0.0

    @property
    def sigma_max_m(self) -> float:
        """One-sigma uncertainty along the worst direction."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.cov)[-1], 0.0)))


def _pair_intersections(robot_xy, ranges, rng, n_pairs, min_sep) -> np.ndarray:
    """Both intersections of the range circles of random well-separated pairs; when noise
    keeps the circles apart, the point where they come closest (h = 0)."""
    n = len(ranges)
    i = rng.integers(0, n, size=4 * n_pairs)
    j = rng.integers(0, n, size=4 * n_pairs)
    d = np.linalg.norm(robot_xy[j] - robot_xy[i], axis=1)
    keep = d >= min_sep
    i, j, d = i[keep][:n_pairs], j[keep][:n_pairs], d[keep][:n_pairs]
    if len(i) == 0:
        return np.zeros((0, 2))
    e = (robot_xy[j] - robot_xy[i]) / d[:, None]
    nrm = np.stack([-e[:, 1], e[:, 0]], axis=1)
    a = (ranges[i] ** 2 - ranges[j] ** 2 + d ** 2) / (2.0 * d)
    h = np.sqrt(np.maximum(ranges[i] ** 2 - a ** 2, 0.0))
    base = robot_xy[i] + a[:, None] * e
    return np.concatenate([base + h[:, None] * nrm, base - h[:, None] * nrm])


def _ring(centre, radius, n_angles, ang0: float = 0.0) -> np.ndarray:
    """Points on the circle of ``radius`` about ``centre``, from angle ``ang0``."""
    ang = ang0 + np.linspace(0.0, 2.0 * math.pi, n_angles, endpoint=False)
    return centre + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def _distinct(points: np.ndarray, order: np.ndarray, radius: float, limit: int) -> list[int]:
    """Non-maximum suppression: indices in ``order`` at least ``radius`` from every kept one."""
    kept: list[int] = []
    for k in order:
        if all(np.linalg.norm(points[k] - points[m]) >= radius for m in kept):
            kept.append(int(k))
            if len(kept) >= limit:
                break
    return kept


def _hypothesis(xy, robot_xy, ranges, scale, loss, inlier_k) -> Hypothesis:
    f = residuals(xy, robot_xy, ranges)
    inl = np.abs(f) <= inlier_k * scale
    n_in = int(inl.sum())
    rms = float(math.sqrt(np.mean(f[inl] ** 2))) if n_in else float("inf")
    # Residual variance from the fit itself (not the nominal sigma): on real rangers the
    # model error (uncalibrated scale) dominates and the covariance should say so.
    dof = max(n_in - 2, 1)
    var = max(float(np.sum(f[inl] ** 2)) / dof, (0.01 * scale) ** 2) if n_in else MAX_VAR
    cov = covariance(normal_matrix(xy, robot_xy, inl), var)
    cost = float(robust_cost(f, scale, loss))
    return Hypothesis(np.asarray(xy, dtype=float).copy(), cost, cov, inl,
                      rms if math.isfinite(rms) else float(MAX_VAR))


def _clean(robot_xy, ranges):
    p = np.asarray(robot_xy, dtype=float).reshape(-1, 2)
    r = np.asarray(ranges, dtype=float).reshape(-1)
    if len(p) != len(r):
        return np.zeros((0, 2)), np.zeros(0)
    ok = np.all(np.isfinite(p), axis=1) & np.isfinite(r) & (r >= 0.0)
    return p[ok], r[ok]


def _minima(starts, p, r, scale, loss, inlier_k, merge_radius, max_hypotheses):
    """Refine ``starts``, keep distinct minima, polish them, return sorted hypotheses."""
    x = irls(starts, p, r, scale, loss)
    x = x[np.all(np.isfinite(x), axis=1)]
    if len(x) == 0:
        return []
    keep = _distinct(x, np.argsort(robust_cost(residuals(x, p, r), scale, loss)), merge_radius, max_hypotheses)
    # Undamped (the Levenberg damping that keeps the search stable crawls along the long
    # valley of a nearly straight path), each step halved until the cost does not rise.
    polished = irls(x[keep], p, r, scale, loss, iterations=POLISH_ITERATIONS, damping=0.0,
                    step_tol=POLISH_STEP_TOL_M, monotone=True, cost_tol=POLISH_COST_TOL)
    hyps = [_hypothesis(xy, p, r, scale, loss, inlier_k) for xy in polished]
    hyps.sort(key=lambda h: h.cost)
    # Polishing can bring two minima together: merge again.
    out: list[Hypothesis] = []
    for h in hyps:
        if all(np.linalg.norm(h.xy - o.xy) >= merge_radius for o in out):
            out.append(h)
    return out


def find_hypotheses(robot_xy: np.ndarray, ranges: np.ndarray, robust_scale_m: float = 0.5, *,
                    loss: str = "soft_l1", inlier_k: float = 3.0, merge_radius_m: float = 1.0,
                    n_pairs: int = 60, n_ring: int = 72, n_starts: int = 6,
                    max_hypotheses: int = 4, seed: int = 0) -> list[Hypothesis]:
    """All distinct local minima of the robust range fit, lowest cost first.

    Empty when the data cannot say anything (fewer than 3 usable ranges, or every position
    the same point). Never raises on bad values, never returns NaN.
    """
    p, r = _clean(robot_xy, ranges)
    scale = float(robust_scale_m) if robust_scale_m and robust_scale_m > 0 else 0.5
    loss = loss if loss in LOSSES else "soft_l1"
    base = baseline_m(p) if len(r) >= 3 else 0.0
    if base < 1e-3:
        return []
    rng = np.random.default_rng(seed)
    # The shortest range's circle: the anchor is on it up to noise, the tightest ring to search.
    k = int(np.argmin(r))
    cands = [_pair_intersections(p, r, rng, n_pairs, 0.25 * base), _ring(p[k], r[k], n_ring)]
    lin = linear_solution(p, r)
    if lin is not None and np.all(np.isfinite(lin)):
        cands.append(lin[None])
    cands = np.concatenate(cands)
    cost = robust_cost(residuals(cands, p, r), scale, loss)
    starts = cands[_distinct(cands, np.argsort(cost), 2.0 * merge_radius_m, n_starts)]
    # The mirror of every start: along a nearly straight path both sides must be explored,
    # or the search would report only the side it happened to find first.
    starts = np.concatenate([starts, mirror(starts, p)])
    return _minima(starts, p, r, scale, loss, inlier_k, merge_radius_m, max_hypotheses)


def scale_consider_cov(xy: np.ndarray, robot_xy: np.ndarray, ranges: np.ndarray,
                       scale_sigma: float, inlier_m: float = 1.5) -> np.ndarray:
    """Covariance of the anchor caused by an unmodelled range scale of one-sigma
    ``scale_sigma``: a scale error ds changes every range by ds * d_i, and the fit moves the
    anchor by g * ds with g = (J^T J)^-1 J^T d. Returns sigma^2 g g^T (2x2, finite)."""
    diff = np.asarray(xy, dtype=float) - robot_xy
    d = np.linalg.norm(diff, axis=1)
    inl = np.abs(d - ranges) <= inlier_m
    if inl.sum() < 3:
        return np.zeros((2, 2))
    J = diff[inl] / np.maximum(d[inl], 1e-6)[:, None]
    g = covariance(J.T @ J, 1.0) @ (J.T @ d[inl])
    out = scale_sigma ** 2 * np.outer(g, g)
    return out if np.all(np.isfinite(out)) and np.abs(out).max() < MAX_VAR else np.zeros((2, 2))


def assess(hyps: list[Hypothesis], robust_scale_m: float = 0.5,
           resolve_chi2: float = 12.0) -> tuple[list[Hypothesis], bool]:
    """(plausible hypotheses, ambiguous). A competitor stays plausible while twice its cost
    excess over the best, in units of the residual variance, is below ``resolve_chi2``
    (a likelihood-ratio test; the variance is the best fit's own when larger than the
    nominal scale, so an uncalibrated ranger does not make noise look like evidence)."""
    if not hyps:
        return [], False
    best = hyps[0]
    s2 = max(robust_scale_m ** 2, best.rms_residual_m ** 2)
    plausible = [best] + [h for h in hyps[1:] if 2.0 * (h.cost - best.cost) / s2 < resolve_chi2]
    return plausible, len(plausible) > 1


def valley_extent(xy: np.ndarray, robot_xy: np.ndarray, ranges: np.ndarray,
                  robust_scale_m: float = 0.5, *, loss: str = "soft_l1", chi2: float = 4.0,
                  n_angles: int = 180) -> float:
    """How far from ``xy`` the cost stays within ``chi2`` (same units as ``assess``) along
    the shortest range's circle: a 1-D profile of the cost valley.

    Why: from a short arc the valley is a curved banana along the range circles and the
    Gauss-Newton covariance, being local, can claim 0.3 m where the fit is 2 m off. The
    profile sees the whole valley. inf when the whole ring fits (robot standing still)."""
    p, r = _clean(robot_xy, ranges)
    if len(r) < 3:
        return float("inf")
    scale = float(robust_scale_m) if robust_scale_m > 0 else 0.5
    k = int(np.argmin(r))
    # The ring through the hypothesis itself, so the profile passes through its minimum.
    rad = max(float(np.linalg.norm(xy - p[k])), 1e-3)
    ang0 = math.atan2(xy[1] - p[k, 1], xy[0] - p[k, 0])
    ring = _ring(p[k], rad, n_angles, ang0 - math.pi)
    cost = robust_cost(residuals(ring, p, r), scale, loss)
    f0 = residuals(xy, p, r)
    c0 = float(robust_cost(f0, scale, loss))
    s2 = max(scale ** 2, float(np.mean(f0 ** 2)))
    ok = 2.0 * (cost - min(c0, cost.min())) / s2 < chi2
    i0 = n_angles // 2  # ang0 sits in the middle of the sweep
    if ok.all():
        return float("inf")
    lo = i0
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = i0
    while hi < n_angles - 1 and ok[hi + 1]:
        hi += 1
    return float(np.max(np.linalg.norm(ring[lo:hi + 1] - xy, axis=1)))
