"""The batch over a log solved by alternation: native range factors on ranges corrected by
a held scale, alternated with the calibration in closed form (refine.py's docstring says why
that is the one joint cost), the scale stepped along its profile where the closed form creeps.
Used by the final refine and the start-up batch."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from .graph import LM_ABSOLUTE_TOL, LM_RELATIVE_TOL, L, X, WorkBudget, elimination_order, levenberg_marquardt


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


def profile_gradient(d, R: RangeArrays, calib, kernel: str, k: float, prior_mean, prior_cov,
                     sigma: np.ndarray | None = None) -> np.ndarray:
    """d f / d s of each calibration's profile cost f(s) = min over the geometry and b / s of
    the joint cost, at a native solve's optimum for the held scales (envelope theorem: the
    partial derivative there, the geometry and b / s held): the range residual
    (s d + s beta - z) / sigma moves by (d + beta) / sigma, the calibration prior by (1, beta)."""
    sigma = R.sigma if sigma is None else sigma  # the ranges' sigmas as weighed
    s, beta = calib[:, 0], calib[:, 1] / calib[:, 0]
    sr, br = s[R.calib], beta[R.calib]
    r = (sr * d + sr * br - R.z) / sigma
    psi = robust_weights(r, kernel, k) * r
    g = np.bincount(R.calib, weights=psi * (d + br) / sigma, minlength=len(calib))
    var = np.diag(prior_cov)
    return g + (s - prior_mean[0]) / var[0] + beta * (s * beta - prior_mean[1]) / var[1]


class ProfileSecant:
    """Secant steps on each scale's profile gradient (profile_gradient): where block coordinate
    descent creeps along the scale-geometry valley (its step shrinks by ~0.95 an iteration),
    the profile's own slope goes to the valley's floor in a few. A step is taken only where
    the two latest slopes show the profile curving up between them, and by at most one prior
    sigma of the scale (``reach``); elsewhere the closed-form step stands (None)."""

    def __init__(self, reach: float):
        self.prev: tuple | None = None
        self.reach = reach

    def step(self, s: np.ndarray, g: np.ndarray, closed: np.ndarray) -> np.ndarray | None:
        prev, self.prev = self.prev, (s.copy(), g.copy())
        if prev is None:
            return None
        ds, dg = s - prev[0], g - prev[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            curv = dg / ds
            out = s - g / curv
        ok = np.isfinite(out) & (curv > 0) & (np.abs(out - s) <= self.reach) & (out > 0)
        if not ok.any():
            return None
        return np.where(ok, out, closed)


def alternating_refine(base_graph, values: gtsam.Values, R: RangeArrays,
                       calib: np.ndarray, read_state, noise, kernel: str, k: float,
                       prior_mean: np.ndarray, prior_cov: np.ndarray, calibrate: bool = True,
                       max_outer: int = 8, max_iterations: int = 100, tol: float = 1e-5,
                       deadline: float | None = None, budget: WorkBudget | None = None):
    """Solve the batch by alternation. ``base_graph``: every factor but the ranges (no
    calibration variables), or a NativeMotion, which makes it at each solve's start values
    (the alternation then also goes on until its linearised factors agree with their exact
    cost to LM's own relative tolerance); ``values``: poses and anchors; ``read_state(values)`` -> (poses
    (K, 3), anchors (J, 2)); ``noise``: the ranges' graph.NoiseCache.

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
    relinearised = hasattr(base_graph, "gap")  # a NativeMotion (refine.py)
    order = None
    secant = ProfileSecant(math.sqrt(prior_cov[0, 0]))
    # Each range weighed by its shared model's sigma (graph.NoiseCache: the calibrated model's
    # own) over the scale, exactly: a model shared again at 1 mm steps of sigma / s made the
    # cost jump as the scale moved, and the alternation wandered at that jump's size.
    sigma, exact = noise.shared(R.sigma), noise.exact
    models, model_of = np.unique(np.column_stack([sigma, R.calib]), axis=0, return_inverse=True)
    model_list = model_of.ravel().tolist()
    # each range's keys and sensor offset: the same in every solve (a whole log's worth)
    ends = list(zip(R.pose_key.tolist(), R.anchor_key.tolist(), [bias_key(c) for c in R.calib.tolist()],
                    [gtsam.Pose2(x, y, 0.0) for x, y in R.offset.tolist()]))
    for n_outer in range(1, max_outer + 1):
        graph = base_graph(values) if relinearised else gtsam.NonlinearFactorGraph(base_graph)
        s = calib[R.calib, 0]
        zc = R.z / s
        scaled = [exact(float(sg / abs(calib[int(m), 0]))) for sg, m in models]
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
        for (pk, ak, bk, off), z, n in zip(ends, zc.tolist(), model_list):
            add(factor(pk, ak, bk, z, scaled[n], off))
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
                secant.prev = None
                continue
            fallback = None
        # an outer iteration that lowered the joint cost by less than LM's own tolerance on it
        # ends the alternation as it ends an LM: the calibration's last steps then move the
        # cost by nothing (the inner solves stop at that tolerance, so they disagree a little)
        flat = 0.0 <= last_cost - cost <= LM_RELATIVE_TOL * cost + LM_ABSOLUTE_TOL
        last_cost = cost
        poses, anchors = read_state(values)
        d = distances(R, poses, anchors)
        new, covs = calibration_step(d, R.z, sigma, R.calib, kernel, k, prior_mean, prior_cov, calib)
        grad = profile_gradient(d, R, calib, kernel, k, prior_mean, prior_cov, sigma)
        stepped = secant.step(calib[:, 0], grad, new[:, 0]) if hold_off <= 0 else None
        change = float(np.max(np.abs(new - calib))) if len(calib) else 0.0
        done = (change < tol or flat) and settled
        if stepped is not None and n_outer < max_outer - 1 and not done:
            # along the profile the scale and the geometry move together; kept only if the
            # next solve's cost is lower, else back to the closed-form step
            fallback = (gtsam.Values(values), new.copy())
            calib = np.column_stack([stepped, stepped * calib[:, 1] / calib[:, 0]])
            hist = []
            if _out_of_budget(deadline, budget):
                values, calib = fallback[0], fallback[1].copy()
                break
            continue
        calib = new
        if done or _out_of_budget(deadline, budget):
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


def _out_of_budget(deadline: float | None, budget: WorkBudget | None) -> bool:
    return (budget is not None and budget.spent) or (deadline is not None and time.monotonic() >= deadline)
