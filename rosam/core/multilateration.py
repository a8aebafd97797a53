"""Robust multilateration: the point whose distances to known points best match measured
ranges (numpy only). The shared primitives, and the single best fit built on them.

One least-squares problem serves every caller, with the roles swapped as needed:
- an anchor from the robot's (dead-reckoned or smoothed) positions and its ranges: the EKF's
  delayed initialisation (``multilaterate`` here) and the smoother's anchor fits (the
  multi-hypothesis search in ``rosam.core.hypotheses``, built on these primitives);
- the robot's start position from ranges to known anchors (``rosam.core.trilateration``).

Primitives: residuals, robust losses and their IRLS weights, the points' principal frame and
the mirror image across its main axis (points on a line leave two mirror-image solutions of
equal cost), the closed-form linear solution, and a vectorised robust Gauss-Newton (IRLS)
that refines many starts at once; run with a tight tolerance it is also the final polish (a
2-parameter problem needs no general optimiser: scipy.optimize cost every cold start 0.25-1 s
of import time).

The single best fit (``multilaterate``): a coarse grid of the mean absolute residual (an L1
cost: wide basins, robust to the few-metre outliers of real rangers) finds candidate minima,
with the linear solution as one more start; each start is refined by Gauss-Newton in which
residuals beyond 3 sigma get zero weight (IRLS with a truncated quadratic). The residual scale
is re-estimated from the winner and the fit redone while it shrinks. The mirror of the winner
is always tried, and the fit reports the cost gap to the best distinct competitor, so a caller
can wait for data that separates them rather than guess. The grid is laid out on the points'
principal axes, centred on their mean: the result does not depend on the frame the points are
given in (an axis-aligned grid made the EKF's map depend on the start heading).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Robust losses, in scipy.optimize.least_squares' conventions (rho of z = (f / C)^2, the cost
# 0.5 C^2 sum rho), plus "truncated": a quadratic cut off at TRUNCATE_SIGMAS (zero weight
# beyond, the single best fit's loss).
LOSSES = ("soft_l1", "huber", "cauchy", "linear", "truncated")
TRUNCATE_SIGMAS = 3.0
MAD_TO_SIGMA = 1.4826  # a normal's sigma from its median absolute deviation
DISTANCE_FLOOR_M = 1e-6  # keeps the Jacobian finite at a point on top of a known one
MAX_VAR = 1e8  # covariance eigenvalue caps: finite (never inf/NaN) in degenerate directions
MIN_VAR = 1e-8

SCALE_SHRINK = 0.8  # refit while the robust scale shrinks below this fraction (outlier-bound pass)
DISTINCT_SIGMAS = 4.0  # a competing minimum counts when farther than this many fit sigmas
DISTINCT_MARGIN_M = 0.5  # ... plus this distance
GRID_MARGIN_M = 1.0  # the grid reaches this far beyond every possible solution
GRID_STARTS = 6  # local minima of the grid refined as starts
REFITS = 4  # at most this many refits with a re-estimated scale
GN_ITERATIONS = 15
GN_STEP_TOL_M = 1e-6  # Gauss-Newton stops below this step
GRID_SUBSAMPLE = 150  # the grid only finds basins: at most about this many ranges feed it
MAX_CONDITION = 1e8  # a fit whose normal matrix is worse conditioned is not a point


# ------------------------------------------------------------------ residuals and losses

def residuals(xy, points, distances) -> np.ndarray:
    """Predicted minus measured distance, (..., N) for candidate points ``xy`` (..., 2)."""
    xy = np.asarray(xy, dtype=float)
    return np.hypot(xy[..., None, 0] - points[:, 0], xy[..., None, 1] - points[:, 1]) - distances


def rho(z: np.ndarray, loss: str) -> np.ndarray:
    if loss == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if loss == "cauchy":
        return np.log1p(z)
    if loss == "huber":
        return np.where(z <= 1.0, z, 2.0 * np.sqrt(np.maximum(z, 1.0)) - 1.0)
    if loss == "truncated":
        return np.minimum(z, TRUNCATE_SIGMAS ** 2)
    return z


def weight(z: np.ndarray, loss: str) -> np.ndarray:
    """rho'(z): the IRLS weight on f^2."""
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "truncated":
        return (z < TRUNCATE_SIGMAS ** 2).astype(float)
    return np.ones_like(z)


def robust_cost(res: np.ndarray, scale: float, loss: str = "soft_l1") -> np.ndarray:
    """0.5 * C^2 * sum rho((f/C)^2) along the last axis."""
    return 0.5 * scale * scale * rho((res / scale) ** 2, loss).sum(axis=-1)


# ------------------------------------------------------------------ geometry

def principal_frame(points) -> tuple[np.ndarray, np.ndarray]:
    """(centre, 2x2 rotation whose rows are the main and the cross axis of ``points``)."""
    c = points.mean(0)
    if len(points) < 2:
        return c, np.eye(2)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    if vt.shape[0] < 2:
        return c, np.eye(2)
    return c, vt


def straightness(points) -> float:
    """sqrt(lambda_min / lambda_max) of the points' scatter: 0 on a perfect line, where the
    mirror image across it fits as well; 1 for a round cloud."""
    if len(points) < 2:
        return 0.0
    s = np.linalg.svd(points - points.mean(0), compute_uv=False)
    return float(s[-1] / s[0]) if len(s) == 2 and s[0] > 0 else 0.0


def mirror(xy, points) -> np.ndarray:
    """``xy`` (..., 2) reflected across the main axis of ``points`` (the straight-path ambiguity)."""
    c, axes = principal_frame(points)
    u = axes[0]
    p = np.asarray(xy, dtype=float) - c
    return c + 2.0 * (p @ u)[..., None] * u - p


def baseline_m(points) -> float:
    """Largest distance between two points (subsampled to stay O(200^2))."""
    p = points if len(points) <= 200 else points[:: int(math.ceil(len(points) / 200))]
    if len(p) < 2:
        return 0.0
    d = p[:, None, :] - p[None, :, :]
    return float(math.sqrt(np.max(np.einsum("ijk,ijk->ij", d, d))))


def linear_solution(points, distances) -> np.ndarray | None:
    """Closed form: differences of squared ranges (each against the first) are linear in the
    position. Least squares over all rows; None when the points are too close to a line to
    fix both axes."""
    A = 2.0 * (points[1:] - points[0])
    b = distances[0] ** 2 - distances[1:] ** 2 + np.sum(points[1:] ** 2, axis=1) - np.sum(points[0] ** 2)
    s = np.linalg.svd(A, compute_uv=False) if len(A) >= 2 else np.zeros(1)
    if len(s) < 2 or s[-1] < 1e-6 * max(s[0], 1e-12) or s[-1] < 1e-9:
        return None
    return np.linalg.lstsq(A, b, rcond=None)[0]


# ------------------------------------------------------------------ refinement

def irls(starts, points, distances, scale: float, loss: str = "soft_l1", *, iterations: int = 25,
         damping: float = 1e-3, step_tol: float = 1e-4, monotone: bool = False,
         cost_tol: float = 0.0) -> np.ndarray:
    """Robust Gauss-Newton (iteratively reweighted least squares) from K starts (K, 2) at
    once, Levenberg-damped by ``damping`` times the normal matrix's trace; stops when every
    step is below ``step_tol``. Two unknowns per start, so a closed-form 2x2 solve each. A
    start left with fewer than 3 weighted ranges stays where it is (it is not a fit).
    ``monotone``: each step is halved until the robust cost does not rise (the polish: an
    undamped step is fast along a long flat valley but may overshoot); a start also stops
    once its cost falls by no more than ``cost_tol`` (relative) in a step."""
    x = np.array(starts, dtype=float).reshape(-1, 2)
    cap = max(float(distances.max()), 1.0)
    for _ in range(iterations):
        diff = x[:, None, :] - points[None, :, :]
        dist = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), DISTANCE_FLOOR_M)
        f = dist - distances[None, :]
        J = diff / dist[..., None]
        w = weight((f / scale) ** 2, loss)
        H = np.einsum("kn,kni,knj->kij", w, J, J)
        g = np.einsum("kn,kni,kn->ki", w, J, f)
        H = H + (damping * np.trace(H, axis1=1, axis2=2) + 1e-9)[:, None, None] * np.eye(2)
        det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] * H[:, 1, 0]
        det = np.where(np.abs(det) < 1e-18, 1e-18, det)
        step = np.stack([H[:, 1, 1] * g[:, 0] - H[:, 0, 1] * g[:, 1],
                         H[:, 0, 0] * g[:, 1] - H[:, 1, 0] * g[:, 0]], axis=1) / det[:, None]
        step[np.count_nonzero(w, axis=1) < 3] = 0.0
        # Cap the step: far from the minimum a range-only Gauss-Newton step can overshoot.
        n = np.linalg.norm(step, axis=1)
        step = step * np.minimum(1.0, cap / np.maximum(n, 1e-12))[:, None]
        if monotone:
            cost = robust_cost(f, scale, loss)
            step, new = _descending(x, step, points, distances, scale, loss, cost)
            n = np.where(cost - new > cost_tol * cost, n, 0.0)  # no descent left: converged
        x = x - step
        if np.all(n < step_tol):
            break
    return x


def _descending(x, step, points, distances, scale, loss, cost, halvings: int = 12):
    """(``step`` halved per start until the cost at ``x - step`` is not above ``cost``, zero
    where no halving gets there; the cost after it)."""
    t = np.ones(len(x))
    for _ in range(halvings):
        new = robust_cost(residuals(x - t[:, None] * step, points, distances), scale, loss)
        ok = new <= cost
        if ok.all():
            break
        t = np.where(ok, t, 0.5 * t)
    return step * np.where(ok, t, 0.0)[:, None], np.where(ok, new, cost)


def normal_matrix(xy, points, mask) -> np.ndarray:
    """J^T J of the ranges in ``mask`` at ``xy`` (zero when none)."""
    diff = np.asarray(xy, dtype=float) - points[mask]
    J = diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), DISTANCE_FLOOR_M)[:, None]
    return J.T @ J


def covariance(JtJ, var: float) -> np.ndarray:
    """var (J^T J)^-1 with its eigenvalues held in [MIN_VAR, MAX_VAR]: finite in a degenerate
    direction."""
    w, v = np.linalg.eigh(JtJ)
    inv = np.where(w > 1e-12, 1.0 / np.maximum(w, 1e-12), MAX_VAR)
    return (v * np.clip(var * inv, MIN_VAR, MAX_VAR)) @ v.T


# ------------------------------------------------------------------ the single best fit

@dataclass
class Fit:
    xy: np.ndarray  # (2,)
    cov: np.ndarray  # (2, 2): sigma^2 (J^T J)^-1 over the inliers
    sigma: float  # robust std of the residuals (m), floored
    inliers: int
    cost: float  # truncated chi-square cost at xy
    runner_up_gap: float  # cost gap to the best distinct competing minimum (inf when none)
    rms: float  # rms residual over the inliers (m)


def chi2_cost(r, sigma: float) -> float:
    """The truncated cost in chi-square units (the fit's cost and its gaps)."""
    return float(2.0 * robust_cost(r, sigma, "truncated") / sigma ** 2)


def refine(start, points, distances, sigma: float):
    """Gauss-Newton from ``start`` over the ranges within 3 sigma. Damped like the search:
    undamped, it oscillated along the long valley of a nearly straight path and stopped
    wherever its iterations ran out."""
    return irls(start, points, distances, sigma, "truncated", iterations=GN_ITERATIONS, step_tol=GN_STEP_TOL_M)[0]


def grid_minima(points, distances, cells: int, k: int = GRID_STARTS) -> list[np.ndarray]:
    """Up to ``k`` local minima of the L1 cost on a grid covering every possible solution,
    laid out on the points' principal axes (frame independent)."""
    c, axes = principal_frame(points)
    local = (points - c) @ axes.T
    half = float(distances.max() + np.max(np.abs(local)) + GRID_MARGIN_M)
    u = np.linspace(-half, half, cells)
    gu, gv = np.meshgrid(u, u, indexing="ij")
    cost = np.zeros_like(gu)
    for chunk in np.array_split(np.arange(len(distances)), max(1, len(distances) // 64)):
        du = gu[..., None] - local[chunk, 0]
        dv = gv[..., None] - local[chunk, 1]
        cost += np.abs(np.hypot(du, dv) - distances[chunk]).sum(-1)
    pad = np.pad(cost, 1, constant_values=np.inf)
    is_min = np.ones_like(cost, dtype=bool)
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            if i or j:
                is_min &= cost <= pad[1 + i:1 + i + cells, 1 + j:1 + j + cells]
    idx = np.argwhere(is_min)
    order = np.argsort(cost[is_min])[:k]
    return [c + np.array([u[idx[o, 0]], u[idx[o, 1]]]) @ axes for o in order]


def _robust_sigma(xy, points, distances, floor: float, mask=None) -> float:
    r = residuals(xy, points, distances)
    if mask is not None:
        r = r[mask]
    return max(MAD_TO_SIGMA * float(np.median(np.abs(r))), floor)


def multilaterate(points, distances, sigma_floor: float = 0.05, grid: int = 60,
                  min_points: int = 4) -> Fit | None:
    """The robust least-squares point for ``distances`` (N,) measured from ``points`` (N, 2),
    with its covariance and the gap to the runner-up minimum; None when it cannot be fitted
    (too few points, non-finite input, or a degenerate geometry)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    distances = np.asarray(distances, dtype=float).reshape(-1)
    if len(distances) < min_points or not (np.all(np.isfinite(points)) and np.all(np.isfinite(distances))):
        return None
    if len(np.unique(points.round(6), axis=0)) < 3:
        return None
    step = max(1, len(distances) // GRID_SUBSAMPLE)
    starts = grid_minima(points[::step], distances[::step], grid)
    linear = linear_solution(points, distances)
    # Residual scale from the best grid start, refined once, then held fixed so every
    # candidate is scored on the same scale. One-sided outliers (NLOS: ranges only longer)
    # drag the first pass and inflate the scale: refit while the scale still shrinks clearly.
    a = refine(starts[0], points, distances, sigma=max(float(distances.max()), 1.0))
    sigma = _robust_sigma(a, points, distances, sigma_floor)
    for _ in range(REFITS):
        a = refine(a, points, distances, sigma)
        new = _robust_sigma(a, points, distances, sigma_floor)
        if new >= SCALE_SHRINK * sigma:
            break
        sigma = new
    candidates = []
    for s in starts + [mirror(a, points)] + ([linear] if linear is not None else []):
        ac = refine(s, points, distances, sigma)
        candidates.append((chi2_cost(residuals(ac, points, distances), sigma), ac))
    candidates.sort(key=lambda c: c[0])
    cost, best = candidates[0]
    inl = np.abs(residuals(best, points, distances)) < TRUNCATE_SIGMAS * sigma
    JtJ = normal_matrix(best, points, inl)
    if inl.sum() < min(min_points, 3) or np.linalg.cond(JtJ) > MAX_CONDITION:
        return None
    sigma = _robust_sigma(best, points, distances, sigma_floor, inl)
    cov = covariance(JtJ, sigma ** 2)
    far = DISTINCT_SIGMAS * float(np.sqrt(np.max(np.linalg.eigvalsh(cov)))) + DISTINCT_MARGIN_M
    gaps = [c[0] - cost for c in candidates[1:] if np.hypot(*(c[1] - best)) > far]
    rms = float(np.sqrt(np.mean(residuals(best, points, distances)[inl] ** 2)))
    return Fit(best, cov, sigma, int(inl.sum()), cost, min(gaps) if gaps else float("inf"), rms)
