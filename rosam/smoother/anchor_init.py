"""Anchor initialisation from data alone: robust multilateration of one unknown anchor from a
short batch of robot positions (dead-reckoned or smoothed) and the ranges measured there.

Why not a random start: range-only cost surfaces have wrong minima (batch LM from random
beacons on Plaza falls into one about one run in three), so the smoother only adds an anchor
once this module has found it from the data, with the ambiguity made explicit:

* Candidates: the linear closed form (differences of squared ranges), circle-circle
  intersections of random well-separated pairs (RANSAC-style minimal sets) and a ring of
  points on the shortest range's circle. Each is scored with a robust cost over all ranges.
* The best distinct candidates, plus their mirror images across the path's principal line,
  are refined by a vectorised robust Gauss-Newton (IRLS), and the surviving distinct minima
  are polished by ``scipy.optimize.least_squares`` with a robust loss.
* Mirror ambiguity: along a straight path the reflection of the anchor across the path fits
  the ranges exactly as well. Hypotheses stay separate until a likelihood-ratio test on the
  robust costs (``resolve_chi2``, in units of the residual variance) says one is clearly
  better; until then the initialiser answers None (unless asked for ambiguous results).

Range scale and offset are NOT estimated here: with one anchor they trade off against its
distance unless the robot goes around it, so calibration is left to the smoother. A ~7 %
long ranger therefore pushes the initial anchor outward by up to ~7 % of its distance; the
smoother's first batch solve (with calibration variables) removes that.

numpy and scipy only (no gtsam): cheap to import and to test.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

LOSSES = ("soft_l1", "huber", "cauchy", "linear")

# Eigenvalue caps keep covariances finite (never inf/NaN) in degenerate directions.
_MAX_VAR = 1e8
_MIN_VAR = 1e-8
_FORCE = 1 << 30  # new_since_solve value that forces the next try_initialize to solve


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


@dataclass
class AnchorInit:
    anchor: str
    xy: np.ndarray                  # (2,) best hypothesis
    cov: np.ndarray                 # (2, 2)
    hypotheses: list[np.ndarray]    # plausible positions, best first (one when resolved)
    ambiguous: bool                 # more than one hypothesis is still plausible
    inlier_fraction: float
    rms_residual_m: float
    n_used: int                     # ranges in the batch that produced this
    # Range scale seen by this anchor's batch (measured = scale * true, on top of any
    # calibration given by set_calibration); 1.0 with sigma None when not estimated.
    range_scale: float = 1.0
    range_scale_sigma: float | None = None
    # Worst one-sigma of the fit from range noise alone (``cov`` may also hold the effect of
    # an uncalibrated scale, see AnchorInitializer.scale_sigma); this is what is gated.
    fit_sigma_m: float = 0.0


# --------------------------------------------------------------------------------------------
# robust cost (scipy.optimize.least_squares conventions: rho of z = (f / C)^2, times C^2)

def _rho(z: np.ndarray, loss: str) -> np.ndarray:
    if loss == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if loss == "cauchy":
        return np.log1p(z)
    if loss == "huber":
        return np.where(z <= 1.0, z, 2.0 * np.sqrt(np.maximum(z, 1.0)) - 1.0)
    return z


def _rho_prime(z: np.ndarray, loss: str) -> np.ndarray:
    """The IRLS weight on f^2."""
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    return np.ones_like(z)


def robust_cost(res: np.ndarray, scale: float, loss: str = "soft_l1") -> np.ndarray:
    """0.5 * C^2 * sum rho((f/C)^2) along the last axis."""
    return 0.5 * scale * scale * _rho((res / scale) ** 2, loss).sum(axis=-1)


def _residuals(cands: np.ndarray, robot_xy: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """(K, N) predicted minus measured range for K candidate anchors."""
    return np.hypot(cands[:, None, 0] - robot_xy[None, :, 0],
                    cands[:, None, 1] - robot_xy[None, :, 1]) - ranges[None, :]


# --------------------------------------------------------------------------------------------
# geometry helpers

def path_axis(robot_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(centroid, unit principal direction, straightness = sqrt(lambda_min / lambda_max)).
    Straightness 0 is a perfect line: the anchor's mirror across it fits equally well."""
    c = robot_xy.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((robot_xy - c).T) + 1e-12 * np.eye(2))
    return c, v[:, 1], float(math.sqrt(max(w[0], 0.0) / max(w[1], 1e-12)))


def mirror(xy: np.ndarray, centroid: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Reflect points (..., 2) across the line through ``centroid`` along unit ``axis``."""
    d = np.asarray(xy, dtype=float) - centroid
    return centroid + 2.0 * (d @ axis)[..., None] * axis - d


def baseline_m(robot_xy: np.ndarray) -> float:
    """Largest distance between two robot positions (subsampled to stay O(200^2))."""
    p = robot_xy if len(robot_xy) <= 200 else robot_xy[:: int(math.ceil(len(robot_xy) / 200))]
    if len(p) < 2:
        return 0.0
    d = p[:, None, :] - p[None, :, :]
    return float(math.sqrt(np.max(np.einsum("ijk,ijk->ij", d, d))))


def linear_solution(robot_xy: np.ndarray, ranges: np.ndarray) -> np.ndarray | None:
    """Closed form from |a - p|^2 = r^2 minus its mean: -2 (p - pbar) . a = r^2 - |p|^2 - mean.
    Least squares over all rows; None when the path is too close to a line to fix both axes."""
    p2 = np.sum(robot_xy ** 2, axis=1)
    b = ranges ** 2 - p2
    A = -2.0 * (robot_xy - robot_xy.mean(axis=0))
    b = b - b.mean()
    s = np.linalg.svd(A, compute_uv=False)
    if s[-1] < 1e-6 * max(s[0], 1e-12) or s[-1] < 1e-9:
        return None
    return np.linalg.lstsq(A, b, rcond=None)[0]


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


def _ring(robot_xy, ranges, n_angles) -> np.ndarray:
    """Points on the shortest range's circle: the anchor is on it up to noise, and the
    shortest circle is the tightest ring to search."""
    k = int(np.argmin(ranges))
    ang = np.linspace(0.0, 2.0 * math.pi, n_angles, endpoint=False)
    return robot_xy[k] + ranges[k] * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def _distinct(points: np.ndarray, order: np.ndarray, radius: float, limit: int) -> list[int]:
    """Non-maximum suppression: indices in ``order`` at least ``radius`` from every kept one."""
    kept: list[int] = []
    for k in order:
        if all(np.linalg.norm(points[k] - points[m]) >= radius for m in kept):
            kept.append(int(k))
            if len(kept) >= limit:
                break
    return kept


# --------------------------------------------------------------------------------------------
# refinement

def _irls(starts, robot_xy, ranges, scale, loss, iters=25) -> np.ndarray:
    """Damped robust Gauss-Newton for K starts at once (2 unknowns each, so a closed-form
    2x2 solve per start): cheap enough to run from many starts at every call."""
    x = np.array(starts, dtype=float)
    lam = 1e-3
    for _ in range(iters):
        diff = x[:, None, :] - robot_xy[None, :, :]
        dist = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), 1e-6)
        f = dist - ranges[None, :]
        J = diff / dist[..., None]
        w = _rho_prime((f / scale) ** 2, loss)
        H = np.einsum("kn,kni,knj->kij", w, J, J)
        g = np.einsum("kn,kni,kn->ki", w, J, f)
        H = H + lam * (np.trace(H, axis1=1, axis2=2)[:, None, None] + 1e-9) * np.eye(2)
        det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] * H[:, 1, 0]
        det = np.where(np.abs(det) < 1e-18, 1e-18, det)
        step = np.stack([H[:, 1, 1] * g[:, 0] - H[:, 0, 1] * g[:, 1],
                         H[:, 0, 0] * g[:, 1] - H[:, 1, 0] * g[:, 0]], axis=1) / det[:, None]
        # Cap the step: far from the minimum a range-only Gauss-Newton step can overshoot.
        n = np.linalg.norm(step, axis=1)
        cap = np.maximum(ranges.max(), 1.0)
        step = step * np.minimum(1.0, cap / np.maximum(n, 1e-12))[:, None]
        x = x - step
        if np.all(n < 1e-4):
            break
    return x


def _polish(x0, robot_xy, ranges, scale, loss) -> np.ndarray:
    def fun(a):
        return np.linalg.norm(robot_xy - a, axis=1) - ranges

    def jac(a):
        diff = a - robot_xy
        return diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-6)[:, None]

    try:
        r = least_squares(fun, x0, jac=jac, loss=loss, f_scale=scale, method="trf",
                          x_scale=1.0, max_nfev=50)
    except (ValueError, np.linalg.LinAlgError):
        return np.asarray(x0, dtype=float)
    return r.x if np.all(np.isfinite(r.x)) else np.asarray(x0, dtype=float)


def _hypothesis(xy, robot_xy, ranges, scale, loss, inlier_k) -> Hypothesis:
    diff = xy - robot_xy
    dist = np.linalg.norm(diff, axis=1)
    f = dist - ranges
    inl = np.abs(f) <= inlier_k * scale
    n_in = int(inl.sum())
    rms = float(math.sqrt(np.mean(f[inl] ** 2))) if n_in else float("inf")
    # Residual variance from the fit itself (not the nominal sigma): on real rangers the
    # model error (uncalibrated scale) dominates and the covariance should say so.
    dof = max(n_in - 2, 1)
    var = max(float(np.sum(f[inl] ** 2)) / dof, (0.01 * scale) ** 2) if n_in else _MAX_VAR
    u = diff[inl] / np.maximum(dist[inl], 1e-6)[:, None]
    H = u.T @ u if n_in else np.zeros((2, 2))
    w, v = np.linalg.eigh(H)
    inv = np.where(w > 1e-12, 1.0 / np.maximum(w, 1e-12), _MAX_VAR)
    cov = (v * np.clip(var * inv, _MIN_VAR, _MAX_VAR)) @ v.T
    cost = float(robust_cost(f, scale, loss))
    return Hypothesis(np.asarray(xy, dtype=float).copy(), cost, cov, inl,
                      rms if math.isfinite(rms) else float(_MAX_VAR))


def _clean(robot_xy, ranges):
    p = np.asarray(robot_xy, dtype=float).reshape(-1, 2)
    r = np.asarray(ranges, dtype=float).reshape(-1)
    if len(p) != len(r):
        return np.zeros((0, 2)), np.zeros(0)
    ok = np.all(np.isfinite(p), axis=1) & np.isfinite(r) & (r >= 0.0)
    return p[ok], r[ok]


def _minima(starts, p, r, scale, loss, inlier_k, merge_radius, max_hypotheses):
    """Refine ``starts``, keep distinct minima, polish them, return sorted hypotheses."""
    x = _irls(starts, p, r, scale, loss)
    ok = np.all(np.isfinite(x), axis=1)
    x = x[ok]
    if len(x) == 0:
        return []
    cost = robust_cost(_residuals(x, p, r), scale, loss)
    keep = _distinct(x, np.argsort(cost), merge_radius, max_hypotheses)
    hyps = [_hypothesis(_polish(x[k], p, r, scale, loss), p, r, scale, loss, inlier_k)
            for k in keep]
    hyps.sort(key=lambda h: h.cost)
    # Polishing can bring two minima together: merge again.
    out: list[Hypothesis] = []
    for h in hyps:
        if all(np.linalg.norm(h.xy - o.xy) >= merge_radius for o in out):
            out.append(h)
    return out


def multilaterate(robot_xy: np.ndarray, ranges: np.ndarray, robust_scale_m: float = 0.5, *,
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
    centroid, axis, _ = path_axis(p)
    cands = [_pair_intersections(p, r, rng, n_pairs, 0.25 * base), _ring(p, r, n_ring)]
    lin = linear_solution(p, r)
    if lin is not None and np.all(np.isfinite(lin)):
        cands.append(lin[None])
    cands = np.concatenate(cands)
    cost = robust_cost(_residuals(cands, p, r), scale, loss)
    best = _distinct(cands, np.argsort(cost), 2.0 * merge_radius_m, n_starts)
    starts = cands[best]
    # The mirror of every start: along a nearly straight path both sides must be explored,
    # or the search would report only the side it happened to find first.
    starts = np.concatenate([starts, mirror(starts, centroid, axis)])
    return _minima(starts, p, r, scale, loss, inlier_k, merge_radius_m, max_hypotheses)


def fit_with_scale(xy: np.ndarray, robot_xy: np.ndarray, ranges: np.ndarray,
                   robust_scale_m: float = 0.5, *, loss: str = "soft_l1"
                   ) -> tuple[np.ndarray, np.ndarray, float, float] | None:
    """Refit one anchor with a range scale: range = s * |a - p|. (xy, cov 2x2, s, sigma_s)
    or None when the solve fails. Observable from one anchor because odometry fixes metric
    distance along the path (range rate vs distance travelled); its sigma says how well."""
    p, r = _clean(robot_xy, ranges)
    if len(r) < 6:
        return None
    scale = float(robust_scale_m) if robust_scale_m > 0 else 0.5

    def fun(x):
        return x[2] * np.linalg.norm(p - x[:2], axis=1) - r

    def jac(x):
        diff = x[:2] - p
        d = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
        return np.column_stack([x[2] * diff / d[:, None], d])

    try:
        sol = least_squares(fun, np.r_[np.asarray(xy, dtype=float), 1.0], jac=jac,
                            loss=loss if loss in LOSSES else "soft_l1", f_scale=scale,
                            max_nfev=50)
    except (ValueError, np.linalg.LinAlgError):
        return None
    x = sol.x
    if not np.all(np.isfinite(x)) or x[2] <= 0:
        return None
    f = fun(x)
    inl = np.abs(f) <= 3.0 * scale
    if inl.sum() < 6:
        return None
    J = jac(x)[inl]
    var = max(float(np.sum(f[inl] ** 2)) / (inl.sum() - 3), (0.01 * scale) ** 2)
    w, v = np.linalg.eigh(J.T @ J)
    cov = (v * np.clip(var / np.maximum(w, 1e-12), _MIN_VAR, _MAX_VAR)) @ v.T
    return x[:2].copy(), cov[:2, :2].copy(), float(x[2]), float(math.sqrt(cov[2, 2]))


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
    w, v = np.linalg.eigh(J.T @ J)
    inv = (v / np.maximum(w, 1e-12)) @ v.T
    g = inv @ (J.T @ d[inl])
    out = scale_sigma ** 2 * np.outer(g, g)
    return out if np.all(np.isfinite(out)) and np.abs(out).max() < _MAX_VAR else np.zeros((2, 2))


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
    ang = ang0 + np.linspace(-math.pi, math.pi, n_angles, endpoint=False)
    ring = p[k] + rad * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    res = _residuals(ring, p, r)
    cost = robust_cost(res, scale, loss)
    c0 = float(robust_cost(_residuals(np.asarray(xy, dtype=float)[None], p, r), scale, loss)[0])
    f0 = np.linalg.norm(xy - p, axis=1) - r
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


def resolve_with(hypotheses: list[np.ndarray], robot_xy: np.ndarray, ranges: np.ndarray,
                 robust_scale_m: float = 0.5, *, loss: str = "soft_l1",
                 resolve_chi2: float = 12.0, refine: bool = True,
                 merge_radius_m: float = 1.0) -> tuple[list[Hypothesis], bool]:
    """Re-score kept hypotheses on (new or longer) data: each is refined locally (or only
    evaluated with ``refine=False``), then the same test as ``assess``. Lets the smoother
    keep the mirror pair alive cheaply and pick the winner once the path bends."""
    p, r = _clean(robot_xy, ranges)
    starts = np.array([np.asarray(h, dtype=float).reshape(2) for h in hypotheses])
    starts = starts[np.all(np.isfinite(starts), axis=1)] if len(starts) else starts
    if len(r) < 3 or len(starts) == 0:
        return [], False
    scale = float(robust_scale_m) if robust_scale_m > 0 else 0.5
    loss = loss if loss in LOSSES else "soft_l1"
    if refine:
        hyps = _minima(starts, p, r, scale, loss, 3.0, merge_radius_m, len(starts))
    else:
        hyps = sorted((_hypothesis(s, p, r, scale, loss, 3.0) for s in starts), key=lambda h: h.cost)
    return assess(hyps, scale, resolve_chi2)


# --------------------------------------------------------------------------------------------
# the accumulating initialiser the smoother calls at every range

@dataclass
class _Track:
    t: list[float] = field(default_factory=list)
    xy: list[np.ndarray] = field(default_factory=list)
    r: list[float] = field(default_factory=list)
    new_since_solve: int = 0
    interval: float = 0.0               # ranges to wait before the next solve (backoff)
    geometry_at_solve: tuple[float, float] = (0.0, 0.0)  # (straightness, baseline) then
    solved_once: bool = False
    latest: AnchorInit | None = None    # last computed result, ambiguous or not
    resolved: AnchorInit | None = None  # first unambiguous result; sticky


class AnchorInitializer:
    """Accumulates (robot position, range) per anchor and multilaterates when the batch can
    fix the anchor.

    Options (defaults suit radio/UWB rangers with ~0.5 m noise and a few % outliers):
      min_ranges=10        ranges before trying at all (3 fix a point; 10 out-vote outliers)
      min_baseline_m=4.0   the robot must have moved this far (largest distance between two
                           positions): a standing robot only says "somewhere on a circle"
      max_window=150       ranges kept per anchor; when full the older half is thinned by
                           two, so the batch keeps its old baseline at bounded cost
      robust_scale_m=0.5   loss scale and inlier unit (about the range noise sigma)
      recompute_every=5    re-solve only after this many new ranges (cheap at every call);
                           each unresolved solve stretches the interval by 1.5x, up to
                           max_backoff x recompute_every, so a robot that never turns does
                           not pay a solve every few ranges for the whole log
      max_backoff=4        (a bend or a longer baseline since the last solve ends the wait)
      resolve_chi2=12.0    likelihood-ratio threshold that a mirror/competitor must exceed
      max_sigma_m=2.0      the winner's worst one-sigma must be below this to be returned
      max_extent_m=1.5     ...and its cost valley (``valley_extent``) no longer than this:
                           the covariance alone is too optimistic from a short arc
      min_inlier_fraction=0.6  fewer inliers than this: the fit is not trusted yet
      fit_scale=False      once resolved, refit with a per-anchor range scale and keep it
                           when the batch fixes it (sigma <= max_scale_sigma, within
                           scale_bounds); the smoother may use it to start its calibration
      max_scale_sigma=0.02
      scale_bounds=(0.8, 1.25)  a scale outside is a wrong fit, not a ranger
      scale_sigma=0.05     how far an uncalibrated range scale may be from 1 (one sigma);
                           its effect on the fitted anchor is added to the covariance
                           (a consider covariance): the fit cannot see a scale error, which
                           moves the anchor radially by ~scale error x distance. 0 disables
      loss="soft_l1"       robust loss (soft_l1, huber, cauchy, linear), scipy's names
      seed=0               RNG seed of the minimal-set sampling (results are repeatable)
    """

    def __init__(self, min_ranges: int = 10, min_baseline_m: float = 4.0, max_window: int = 150,
                 robust_scale_m: float = 0.5, *, recompute_every: int = 5, max_backoff: int = 4,
                 resolve_chi2: float = 12.0, max_sigma_m: float = 2.0,
                 max_extent_m: float = 1.5, min_inlier_fraction: float = 0.6,
                 fit_scale: bool = False, max_scale_sigma: float = 0.02,
                 scale_bounds: tuple[float, float] = (0.8, 1.25), scale_sigma: float = 0.05,
                 loss: str = "soft_l1", seed: int = 0):
        self.min_ranges = max(int(min_ranges), 3)
        self.min_baseline_m = float(min_baseline_m)
        self.max_window = max(int(max_window), self.min_ranges, 8)
        self.robust_scale_m = float(robust_scale_m) if robust_scale_m > 0 else 0.5
        self.recompute_every = max(int(recompute_every), 1)
        self.max_backoff = max(int(max_backoff), 1)
        self.resolve_chi2 = float(resolve_chi2)
        self.max_sigma_m = float(max_sigma_m)
        self.max_extent_m = float(max_extent_m)
        self.min_inlier_fraction = float(min_inlier_fraction)
        self.fit_scale = bool(fit_scale)
        self.scale_sigma = max(float(scale_sigma), 0.0)
        self.max_scale_sigma = float(max_scale_sigma)
        self.scale_bounds = (float(scale_bounds[0]), float(scale_bounds[1]))
        self.loss = loss if loss in LOSSES else "soft_l1"
        self.seed = int(seed)
        # Range calibration applied before solving (measured = scale * true + offset); the
        # smoother sets it from its own estimate so later anchors start calibrated.
        self.range_scale, self.range_offset = 1.0, 0.0
        self.rejected = 0      # add() calls with non-finite or negative values (ignored)
        self.solves = 0        # multilaterations run (for cost accounting)
        self._tracks: dict[str, _Track] = {}

    # -- accumulation ---------------------------------------------------------------------
    def add(self, anchor: str, robot_xy: np.ndarray, range_m: float, t: float) -> None:
        try:
            xy = np.asarray(robot_xy, dtype=float).reshape(2)
            r, t = float(range_m), float(t)
        except (TypeError, ValueError):
            self.rejected += 1
            return
        if not (np.all(np.isfinite(xy)) and math.isfinite(r) and r >= 0.0 and math.isfinite(t)):
            self.rejected += 1
            return
        tr = self._tracks.setdefault(anchor, _Track())
        tr.t.append(t)
        tr.xy.append(xy)
        tr.r.append(r)
        tr.new_since_solve += 1
        if len(tr.r) > self.max_window:
            self._thin(tr)

    def _thin(self, tr: _Track) -> None:
        half = len(tr.r) // 2
        keep = list(range(0, half, 2)) + list(range(half, len(tr.r)))
        tr.t = [tr.t[k] for k in keep]
        tr.xy = [tr.xy[k] for k in keep]
        tr.r = [tr.r[k] for k in keep]

    def reposition(self, positions_at: Callable[[np.ndarray], np.ndarray]) -> None:
        """Replace the stored robot positions with the caller's current estimate at the
        same times (e.g. after a smoother update moved the trajectory); forces a re-solve."""
        for tr in self._tracks.values():
            if not tr.t or tr.resolved is not None:
                continue
            try:
                xy = np.asarray(positions_at(np.asarray(tr.t)), dtype=float).reshape(-1, 2)
            except (TypeError, ValueError):
                continue
            if len(xy) == len(tr.t) and np.all(np.isfinite(xy)):
                tr.xy = list(xy)
                tr.new_since_solve = _FORCE

    def transform_positions(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        """Map every stored robot position through ``fn`` ((N, 2) -> (N, 2)), e.g. the
        rotation that fixes the frame's heading after start-up; forces a re-solve."""
        for tr in self._tracks.values():
            if not tr.t:
                continue
            xy = np.asarray(fn(np.asarray(tr.xy, dtype=float).reshape(-1, 2)), dtype=float)
            if xy.shape == (len(tr.t), 2) and np.all(np.isfinite(xy)):
                tr.xy = list(xy)
                tr.new_since_solve = _FORCE

    def set_calibration(self, scale: float = 1.0, offset: float = 0.0) -> None:
        """Ranges are corrected as (range - offset) / scale before solving. Ignored when not
        finite or the scale is not positive. Forces a re-solve of unresolved anchors."""
        try:
            scale, offset = float(scale), float(offset)
        except (TypeError, ValueError):
            return
        if not (math.isfinite(scale) and math.isfinite(offset) and scale > 0):
            return
        self.range_scale, self.range_offset = scale, offset
        for tr in self._tracks.values():
            tr.new_since_solve = _FORCE

    def batch(self, anchor: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, robot_xy, ranges) currently held for ``anchor``."""
        tr = self._tracks.get(anchor)
        if tr is None or not tr.r:
            return np.zeros(0), np.zeros((0, 2)), np.zeros(0)
        return np.asarray(tr.t), np.asarray(tr.xy), np.asarray(tr.r)

    def anchors(self) -> list[str]:
        return list(self._tracks)

    def forget(self, anchor: str) -> None:
        self._tracks.pop(anchor, None)

    def latest(self, anchor: str) -> AnchorInit | None:
        """The last computed result even when ambiguous (for display or hypothesis tracking)."""
        tr = self._tracks.get(anchor)
        return None if tr is None else (tr.resolved or tr.latest)

    # -- solving --------------------------------------------------------------------------
    def try_initialize(self, anchor: str, allow_ambiguous: bool = False) -> AnchorInit | None:
        """The anchor's initial estimate, or None while the data cannot fix it (too few
        ranges, too little baseline, mirror ambiguity, too uncertain, too many outliers).
        Once resolved the same result is returned again. With ``allow_ambiguous`` an
        ambiguous result (best hypothesis first, ``ambiguous=True``) is returned too."""
        tr = self._tracks.get(anchor)
        if tr is None:
            return None
        if tr.resolved is not None:
            return tr.resolved
        if not tr.solved_once or tr.new_since_solve >= max(tr.interval, self.recompute_every) \
                or (tr.new_since_solve >= self.recompute_every and self._geometry_changed(tr)):
            tr.latest = self._solve(anchor, tr)
            if tr.latest is not None and not tr.latest.ambiguous and self._good(tr.latest):
                tr.resolved = tr.latest
                return tr.resolved
        res = tr.latest
        if res is None or not self._good(res):
            return None
        return res if (allow_ambiguous or not res.ambiguous) else None

    def _geometry_changed(self, tr: _Track) -> bool:
        """The path bent or grew since the last solve: worth solving before the backoff ends."""
        s0, b0 = tr.geometry_at_solve
        s1, b1 = self._geometry(np.asarray(tr.xy))
        return s1 > s0 + 0.05 or b1 > 1.25 * b0

    @staticmethod
    def _geometry(p: np.ndarray) -> tuple[float, float]:
        return path_axis(p)[2], baseline_m(p)

    def _good(self, res: AnchorInit) -> bool:
        return res.fit_sigma_m <= self.max_sigma_m and res.inlier_fraction >= self.min_inlier_fraction

    def _solve(self, anchor: str, tr: _Track) -> AnchorInit | None:
        if len(tr.r) < self.min_ranges:
            return None
        p = np.asarray(tr.xy)
        r = np.maximum((np.asarray(tr.r) - self.range_offset) / self.range_scale, 0.0)
        if baseline_m(p) < self.min_baseline_m:
            return None
        self.solves += 1
        tr.solved_once, tr.new_since_solve = True, 0
        tr.geometry_at_solve = self._geometry(p)
        tr.interval = min(max(tr.interval, self.recompute_every / 1.5) * 1.5,
                          self.max_backoff * self.recompute_every)
        hyps = multilaterate(p, r, self.robust_scale_m, loss=self.loss, seed=self.seed)
        plausible, ambiguous = assess(hyps, self.robust_scale_m, self.resolve_chi2)
        if not plausible:
            return None
        best = plausible[0]
        if not ambiguous:
            extent = valley_extent(best.xy, p, r, self.robust_scale_m, loss=self.loss)
            if not extent <= self.max_extent_m:
                # Not fixed yet: report it as ambiguous (the valley is the alternative).
                ambiguous = True
        out = AnchorInit(anchor=anchor, xy=best.xy.copy(), cov=best.cov.copy(),
                         hypotheses=[h.xy.copy() for h in plausible], ambiguous=ambiguous,
                         inlier_fraction=best.inlier_fraction,
                         rms_residual_m=best.rms_residual_m, n_used=len(r))
        if self.fit_scale and not ambiguous:
            self._with_scale(out, p, r)
        out.fit_sigma_m = float(math.sqrt(max(np.linalg.eigvalsh(out.cov)[-1], 0.0)))
        if out.range_scale_sigma is None and self.scale_sigma > 0:
            out.cov = out.cov + scale_consider_cov(out.xy, p, r, self.scale_sigma,
                                                   3.0 * self.robust_scale_m)
        return out

    def _with_scale(self, out: AnchorInit, p: np.ndarray, r: np.ndarray) -> None:
        """Replace the scale-free fit by the scaled one when the batch fixes the scale."""
        fit = fit_with_scale(out.xy, p, r, self.robust_scale_m, loss=self.loss)
        if fit is None:
            return
        xy, cov, s, sig = fit
        lo, hi = self.scale_bounds
        # A scaled fit that moves the anchor further than the scale could explain is a
        # different minimum, not a correction.
        moved = float(np.linalg.norm(xy - out.xy))
        if sig > self.max_scale_sigma or not lo <= s <= hi or moved > abs(s - 1.0) * r.max() + 1.0:
            return
        out.xy, out.cov = xy, cov
        out.hypotheses = [xy.copy()]
        out.range_scale, out.range_scale_sigma = s, sig
