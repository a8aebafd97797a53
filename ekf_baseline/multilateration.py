"""Least-squares multilateration of one anchor from robot positions and ranges (numpy only).

Used for the seed's "survey" initialisation: the anchor joins the filter only once this fit
is well conditioned and unambiguous. A straight path leaves two mirror-image solutions of
equal cost; the fit then reports ``None`` and waits for data that separates them, rather
than guessing one.

Method: a coarse grid of the mean absolute residual (an L1 cost: wide basins, robust to the
few-metre outliers of real rangers) finds the candidate minima; each is refined by
Gauss-Newton with outliers (> 3 sigma) given zero weight; the winner must beat the best
candidate far from it (and its own mirror across the path's main axis) by a cost gap.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAD_TO_SIGMA = 1.4826
INLIER_SIGMAS = 3.0


@dataclass
class AnchorFit:
    xy: np.ndarray  # (2,)
    cov: np.ndarray  # (2, 2), from the Gauss-Newton normal equations
    sigma: float  # robust std of the range residuals (m)
    inliers: int
    cost: float  # truncated chi-square cost at xy
    runner_up_gap: float  # cost gap to the best competing minimum (inf when none)
    # d xy / d (scale, offset) of the range model the fit assumed: the anchor is a function
    # of the calibration too, so the filter must carry that correlation (2x2, columns s, b).
    d_calibration: np.ndarray | None = None


def _residuals(a, points, dist):
    return np.hypot(points[:, 0] - a[0], points[:, 1] - a[1]) - dist


def _truncated_cost(r, sigma) -> float:
    return float(np.sum(np.minimum((r / sigma) ** 2, INLIER_SIGMAS ** 2)))


def refine(a0, points, dist, sigma, iterations: int = 15):
    """Gauss-Newton from ``a0`` with inliers only. Returns (a, J^T J over inliers, inliers)."""
    a = np.asarray(a0, dtype=float).copy()
    JtJ = np.zeros((2, 2))
    inl = np.ones(len(dist), dtype=bool)
    for _ in range(iterations):
        diff = a[None, :] - points
        d = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-6)
        r = d - dist
        inl = np.abs(r) < INLIER_SIGMAS * sigma
        if inl.sum() < 3:
            return a, np.zeros((2, 2)), inl
        J = diff[inl] / d[inl, None]
        JtJ = J.T @ J
        g = J.T @ r[inl]
        try:
            step = np.linalg.solve(JtJ + 1e-9 * np.eye(2), -g)
        except np.linalg.LinAlgError:
            break
        a += step
        if np.hypot(*step) < 1e-6:
            break
    return a, JtJ, inl


def _grid_minima(points, dist, cells: int, k: int = 6):
    """Up to ``k`` local minima of the L1 cost on a grid covering every possible anchor."""
    c = points.mean(0)
    half = float(dist.max() + np.max(np.abs(points - c)) + 1.0)
    xs = np.linspace(c[0] - half, c[0] + half, cells)
    ys = np.linspace(c[1] - half, c[1] + half, cells)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cost = np.zeros_like(gx)
    for chunk in np.array_split(np.arange(len(dist)), max(1, len(dist) // 64)):
        dx = gx[..., None] - points[chunk, 0]
        dy = gy[..., None] - points[chunk, 1]
        cost += np.abs(np.hypot(dx, dy) - dist[chunk]).sum(-1)
    pad = np.pad(cost, 1, constant_values=np.inf)
    is_min = np.ones_like(cost, dtype=bool)
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            if i or j:
                is_min &= cost <= pad[1 + i:1 + i + cells, 1 + j:1 + j + cells]
    idx = np.argwhere(is_min)
    order = np.argsort(cost[is_min])[:k]
    return [np.array([xs[idx[o, 0]], ys[idx[o, 1]]]) for o in order]


def _mirror(a, points):
    """``a`` reflected across the main axis of ``points`` (the straight-path ambiguity)."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    u = vt[0]
    p = a - c
    return c + 2.0 * (p @ u) * u - p


def fit_anchor(points, ranges, scale: float = 1.0, offset: float = 0.0, sigma_floor: float = 0.05,
               grid: int = 60) -> AnchorFit | None:
    """Best anchor position for ``ranges`` (z = scale * d + offset) taken at ``points``,
    with its covariance and the gap to the runner-up minimum; None if it cannot be fitted."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    dist = np.maximum((np.asarray(ranges, dtype=float) - offset) / max(scale, 1e-3), 0.0)
    if len(dist) < 4 or not np.all(np.isfinite(points)) or not np.all(np.isfinite(dist)):
        return None
    # The grid only finds basins: a subsample bounds its cost on long surveys.
    step = max(1, len(dist) // 150)
    seeds = _grid_minima(points[::step], dist[::step], grid)
    if not seeds:
        return None
    # Residual scale from the best seed (L1 grid minimum), refined once, then held fixed so
    # every candidate is scored on the same scale.
    a, _, _ = refine(seeds[0], points, dist, sigma=max(dist.max(), 1.0))
    sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(_residuals(a, points, dist)))), sigma_floor)
    # The first pass weighs every range, so one-sided outliers (NLOS: ranges only longer)
    # drag it off and inflate the scale, letting them stay inliers. Re-estimate the scale
    # and refit while the scale still shrinks clearly (> 20 %: the pass was outlier-bound);
    # measured: 20 % NLOS of +1..10 m put a surveyed anchor 3.6 m off with sigma 0.3 m after
    # one pass. Ordinary noise stops at once (Plaza unchanged).
    for _ in range(4):
        a, _, _ = refine(a, points, dist, sigma)
        new = max(MAD_TO_SIGMA * float(np.median(np.abs(_residuals(a, points, dist)))), sigma_floor)
        if new >= 0.8 * sigma:
            break
        sigma = new
    candidates = []
    for s in seeds + [_mirror(a, points)]:
        ac, JtJ, inl = refine(s, points, dist, sigma)
        candidates.append((_truncated_cost(_residuals(ac, points, dist), sigma), ac, JtJ, inl))
    candidates.sort(key=lambda c: c[0])
    cost, best, JtJ, inl = candidates[0]
    if inl.sum() < 4 or np.linalg.cond(JtJ) > 1e8:
        return None
    sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(_residuals(best, points, dist)[inl]))), sigma_floor)
    cov = sigma ** 2 * np.linalg.inv(JtJ)
    # A competitor counts when it is a distinct minimum: farther than 4 sigma of the fit.
    far = 4.0 * float(np.sqrt(np.max(np.linalg.eigvalsh(cov)))) + 0.5
    gaps = [c[0] - cost for c in candidates[1:] if np.hypot(*(c[1] - best)) > far]
    # Implicit derivative of the optimum J^T r = 0 wrt the distances dist = (z - b) / s:
    # d xy = (J^T J)^-1 J^T d dist, with d dist = -(d b + dist d s) / s.
    diff = best[None, :] - points[inl]
    J = diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-6)[:, None]
    A = np.linalg.inv(JtJ)
    sc = max(scale, 1e-3)
    d_cal = np.column_stack([-(A @ (J.T @ dist[inl])) / sc, -(A @ J.sum(0)) / sc])
    return AnchorFit(best, cov, sigma, int(inl.sum()), cost, min(gaps) if gaps else float("inf"), d_cal)
