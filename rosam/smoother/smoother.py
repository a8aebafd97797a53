"""The sliding-window iSAM2 range-only SLAM smoother (the ``rosam`` estimator).

Life of a run:

1. Start-up: keyframes are dead-reckoned from odometry; every range is fed, with the
   dead-reckoned sensor position, to the AnchorInitializer. Once enough anchors are fixed
   (``init_min_anchors``, or one after ``init_max_wait_s``), one batch Levenberg-Marquardt
   solves that first window (poses, anchors, range calibration) and seeds the smoother.
2. Incremental: gtsam's IncrementalFixedLagSmoother (iSAM2 inside) gets one update per
   keyframe: the composed odometry factor and the (gated) range factors since the last one.
   Poses older than ``lag_s`` are marginalised; anchors and calibration are re-stamped at
   every update so they never leave the window. Anchors first seen later join when the
   initialiser fixes them, with their buffered ranges that still hang on window poses.
3. End: ``final_trajectory`` gives every odometry time's pose from the last estimate of its
   keyframes (marginalised keyframes keep theirs); ``refine`` solves the whole log in one
   batch from there and updates anchors and calibration.

Gauge: a prior on the first pose (the start pose given, else the origin) fixes the frame.
Without known anchors ranges observe no global translation or rotation; that prior is all
that fixes them (and the metrics align rigidly for that reason). Known anchors, when given,
get priors with their stated sigma and tie the frame to theirs.

Ranges are held until the next odometry event so the sensor position at the range's time is
interpolated along that step; the range factor then hangs on the latest keyframe with that
offset (the partial odometry), its uncertainty folded into the range sigma.
"""
from __future__ import annotations

import math
import time
from array import array
from collections import deque

import gtsam
import numpy as np

from rosam.core.estimator import AnchorEstimate, Estimate, EstimatorStats, RangeCalibration
from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext
from rosam.core.trilateration import StartFinder
from rosam.core.trajectory import Trajectory

from . import factors as F
from .anchor_init import AnchorInitializer, multilaterate, path_axis, robust_cost
from .config import SmootherConfig
from .graph import (BetweenRecord, C, L, NoiseCache, RangeRecord, X, between,
                    levenberg_marquardt, range_factor)
from .motion import (Increment, MotionNoise, adjoint_inverse, between_many, compose, compose_many,
                     interpolate_relative, odometry_step)
from .refine import RangeArrays, alternating_refine
from .rows import Rows

# Solver failures gtsam raises through pybind: IndeterminantLinearSystemException and other
# C++ exceptions arrive as RuntimeError; a key without value as ValueError / IndexError.
SOLVER_ERRORS = (RuntimeError, ValueError, IndexError, OverflowError, ArithmeticError)

_DEFAULT_WINDOW_POSE_COV = np.diag([0.3 ** 2, 0.3 ** 2, 0.05 ** 2])
_LOCKOUT = 8  # consecutive gate rejections of one anchor after which a range is let through


def _valid(ev) -> bool:
    if not math.isfinite(ev.t):
        return False
    if isinstance(ev, OdometryEvent):
        return math.isfinite(ev.distance) and math.isfinite(ev.dheading)
    if isinstance(ev, RangeEvent):
        return math.isfinite(ev.range) and ev.range >= 0.0 and (
            ev.sigma is None or (math.isfinite(ev.sigma) and ev.sigma > 0.0))
    return False


class Smoother:
    name = "rosam"

    def __init__(self, config: SmootherConfig | None = None, context: EstimatorContext | None = None):
        self.cfg = cfg = config or SmootherConfig()
        context = context or EstimatorContext()
        self.stats = EstimatorStats()
        self.stats.extra.update(keyframes=0, updates=0, anchors_initialised=0, internal_errors=0)
        self._start = np.array(context.start_pose if context.start_pose else (0.0, 0.0, 0.0), dtype=float)
        self._known = {a.id: a for a in context.known_anchors}
        self._lag = cfg.lag_s if (cfg.lag_s and cfg.lag_s > 0 and math.isfinite(cfg.lag_s)) else 1e12
        self._motion = MotionNoise(cfg.odom_sigma_xy_per_sqrt_m, cfg.odom_sigma_theta_per_sqrt_m,
                                   cfg.odom_sigma_theta_per_sqrt_rad, cfg.odom_sigma_floor)
        self._noise = NoiseCache(cfg.robust_kernel, cfg.robust_k)
        F.robust(gtsam.noiseModel.Isotropic.Sigma(1, 1.0), cfg.robust_kernel, cfg.robust_k)  # bad name: fail now
        self._init = AnchorInitializer(min_ranges=cfg.init_min_ranges, robust_scale_m=cfg.range_sigma)
        # Records for refine() only when it can run: a finite source and keep_history. A live
        # (infinite) source keeps only what the window needs, so memory stays flat.
        self._history = bool(cfg.keep_history and context.finite)
        # keyframes (flat arrays: a long run grows by bytes per keyframe, not objects)
        self._kf_t = array("d")
        self._kf_pose = Rows(3)
        self._inc = Increment()
        self._t0: float | None = None
        self._t_last: float | None = None
        self._t_odo: float | None = None
        self._range_only = False
        self._pending: list[RangeEvent] = []
        # (t, keyframe, relative pose) at every odometry event, for the final trajectory
        self._track_t = array("d")
        self._track_k = array("q")
        self._track_rel = Rows(3)
        # The graph's contents as records: the whole log for refine (when kept; always during
        # start-up, whose batch needs them), the window's for recovery.
        self._between_rel = Rows(3)  # keyframe i -> i+1 odometry, for the final trajectory
        self._betweens: list[BetweenRecord] = []
        self._ranges: list[RangeRecord] = []
        self._win_betweens: deque[BetweenRecord] = deque()
        self._win_ranges: deque[RangeRecord] = deque()
        self._n_ranges = 0  # range factors added to the graph so far
        self._buffer: dict[str, list[RangeRecord]] = {}
        self._anchor_index: dict[str, int] = {}
        self._anchor_xy: dict[str, np.ndarray] = {}
        self._anchor_first: dict[str, np.ndarray] = {}
        self._anchor_cov: dict[str, np.ndarray] = {}
        self._anchor_since: dict[str, float] = {}
        self._anchor_prior: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._rejects_in_row: dict[str, int] = {}
        # Each anchor's latest ranges and whether the gate took them: a persistently rejected
        # anchor is re-tested against a fresh multilateration over the smoothed path.
        self._recent: dict[str, deque] = {}
        self._evidence: dict[str, deque] = {}  # the longer stretch the re-fit is made on
        self._calib: dict[int, np.ndarray] = {}
        self._calib_out: RangeCalibration | None = None
        self._calib_cov: dict[int, np.ndarray] = {}
        # incremental phase
        self._isam = None
        self._phase = "startup"
        self._new = self._fresh_batch()
        self._window_lo = 0
        self._kf_cov: np.ndarray | None = None
        self._kf_cov_index = -1
        self._anchors_out: dict[str, AnchorEstimate] = {}
        self._refined = False
        self._first_cov = np.diag([cfg.first_pose_sigma_xy ** 2] * 2 + [cfg.first_pose_sigma_theta ** 2])
        # No start pose but 3+ known anchors (live among surveyed anchors): the frame is the
        # anchors', so the start position comes from the first ranges (events are held until
        # StartFinder fixes it) and the heading from the first metres of motion.
        self._finder: StartFinder | None = None
        self._held: list[Event] = []
        self._heading_known = True
        if context.start_pose is None and len(self._known) >= 3:
            self._finder = StartFinder({a.id: (a.x, a.y) for a in self._known.values()},
                                       window_s=cfg.start_window_s, range_sigma=cfg.start_range_sigma)
            self._heading_known = False
        self._startup_m = 0.0  # distance driven during start-up
        self._good_ranges = 0  # self._n_ranges at the last successful update
        self._refine_only: list[RangeRecord] = []  # buffered ranges on keyframes already marginalised
        # Calibration held at its prior mean while the path is nearly straight (see config);
        # the hold factors' slots in the incremental solver, removed on release.
        self._calib_held = False
        self._hold_idx: list[int] = []
        self._remove_next: list[int] = []

    # ------------------------------------------------------------------ protocol
    def process(self, event: Event) -> None:
        if self._t_last is not None and event.t < self._t_last:
            self.stats.events_dropped += 1
            return
        if not _valid(event):  # the runner's stream guard drops these; a direct caller may not
            self.stats.extra["invalid_events"] = self.stats.extra.get("invalid_events", 0) + 1
            return
        try:
            if self._finder is not None:
                self._hold(event)
                return
            if self._t0 is None:
                self._t0 = event.t
            if isinstance(event, OdometryEvent):
                self._on_odometry(event)
            elif isinstance(event, RangeEvent):
                self._on_range(event)
            self._t_last = event.t
        except Exception as e:  # noqa: BLE001 - process() must never raise; counted and kept
            self._internal_error(e)

    def estimate(self) -> Estimate | None:
        if not self._kf_pose:
            return None
        pose = compose(self._kf_pose[-1], self._inc.pose)
        if not (math.isfinite(pose[0]) and math.isfinite(pose[1]) and math.isfinite(pose[2])):
            return None
        J = adjoint_inverse(self._inc.pose)
        base = self._kf_cov if self._kf_cov is not None else self._startup_cov()
        cov = J @ base @ J.T + self._inc.cov
        return Estimate(t=float(self._t_last), pose=pose, cov=cov, anchors=self._anchors_out,
                        calibration=self.calibration())

    def finish(self) -> None:
        try:
            if self._finder is not None:
                self._begin_without_fix()
            self._flush_pending(force=True)
            if self._kf_pose and (self._inc.distance > 0 or self._track_t and self._track_t[-1] > self._kf_t[-1]):
                self._new_keyframe(self._t_last)
            if self._phase == "startup":
                self._start_incremental(force=True)
            elif self._new["graph"].size() > 0:
                self._update()
            self._update_marginals(anchors=True)
        except Exception as e:  # noqa: BLE001
            self._internal_error(e)

    def final_trajectory(self) -> Trajectory:
        if not self._kf_pose:
            return Trajectory.empty()
        P = self._kf_pose.array().copy()
        if not self._track_t:
            return Trajectory(np.array(self._kf_t), P)
        k = np.frombuffer(self._track_k, dtype=np.int64)
        rel = self._track_rel.array()
        fwd = compose_many(P[k], rel)
        # Blend with the pose reached backwards from the next keyframe, so the path is
        # continuous where a keyframe's correction would otherwise jump.
        has_next = k + 1 < len(P)
        out = fwd.copy()
        if np.any(has_next):
            kn = k[has_next]
            step = self._between_rel.array()[kn]
            back = compose_many(P[kn + 1], between_many(step, rel[has_next]))
            kf_t = np.frombuffer(self._kf_t, dtype=float)
            t0 = kf_t[kn]
            t1 = kf_t[kn + 1]
            w = np.clip((np.frombuffer(self._track_t, dtype=float)[has_next] - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)
            f = fwd[has_next]
            dth = (back[:, 2] - f[:, 2] + np.pi) % (2 * np.pi) - np.pi
            out[has_next, :2] = (1 - w)[:, None] * f[:, :2] + w[:, None] * back[:, :2]
            out[has_next, 2] = (f[:, 2] + w * dth + np.pi) % (2 * np.pi) - np.pi
        t = np.concatenate([[self._kf_t[0]], np.frombuffer(self._track_t, dtype=float)])
        poses = np.vstack([P[:1], out])
        ok = np.all(np.isfinite(poses), axis=1)
        return Trajectory(t[ok], poses[ok])

    def refine(self) -> Trajectory:
        """One batch Levenberg-Marquardt over every factor of the log, from the smoother's
        estimate. Updates keyframes, anchors and calibration (kept only if finite). Without
        history (keep_history off, or an infinite source) there is nothing to solve: the
        smoother's final trajectory is returned as is. Bounded by ``refine_max_s`` (the best
        estimate so far is kept at the limit); a batch whose robust cost is not below the
        smoother's own estimate's is not adopted, so refine never makes the estimate worse."""
        if not self._history:
            self.stats.extra["refine"] = "skipped: no history kept"
            return self.final_trajectory()
        if self.cfg.refine_method == "custom":
            return self._refine_custom()
        try:
            self._refine_alternating()
        except SOLVER_ERRORS as e:
            self._internal_error(e)
        return self.final_trajectory()

    def _refine_custom(self) -> Trajectory:
        """The joint solve with the calibrated CustomFactor (slow: a Python callback per
        range per iteration); kept to check the alternating solve against."""
        try:
            graph, values = self._full_graph()
            result = levenberg_marquardt(graph, values, self.cfg.refine_max_iterations, self._refine_deadline())
            if self._cost_improved(graph, values, result) and self._adopt(result, range(len(self._kf_pose))):
                try:
                    marg = gtsam.Marginals(graph, result)
                    for a, j in self._anchor_index.items():
                        self._anchor_cov[a] = marg.marginalCovariance(L(j))
                    for ck in self._calib:
                        self._calib_cov[ck] = marg.marginalCovariance(ck)
                except SOLVER_ERRORS:
                    pass
                self._refined = True
                self._publish_anchors()
        except SOLVER_ERRORS as e:
            self._internal_error(e)
        return self.final_trajectory()

    def _refine_deadline(self) -> float | None:
        m = self.cfg.refine_max_s
        return time.monotonic() + m if m and m > 0 and math.isfinite(m) else None

    def _cost_improved(self, graph, before: gtsam.Values, after: gtsam.Values) -> bool:
        """The one joint robust cost (every factor, calibrated ranges) went down."""
        e0, e1 = graph.error(before), graph.error(after)
        self.stats.extra["refine_cost"] = [float(e0), float(e1)]
        if math.isfinite(e1) and e1 <= e0:
            return True
        self.stats.extra["refine"] = f"kept the smoother's estimate: batch cost {e0:.6g} -> {e1:.6g}"
        return False

    def _refine_alternating(self) -> None:
        """Native range factors on ranges corrected by the current calibration, alternated
        with a closed-form calibration update (rosam/smoother/refine.py): the same cost."""
        cfg = self.cfg
        recs = self._ranges + self._refine_only
        n_kf = len(self._kf_pose)
        ckeys = list(self._calib)
        cindex = {ck: m for m, ck in enumerate(ckeys)}
        anchors = list(self._anchor_index)
        R = RangeArrays(
            k=np.fromiter((r.k for r in recs), dtype=np.int64, count=len(recs)),
            offset=np.array([r.offset for r in recs], dtype=float).reshape(-1, 2),
            z=np.fromiter((r.z for r in recs), dtype=float, count=len(recs)),
            sigma=np.fromiter((r.sigma for r in recs), dtype=float, count=len(recs)),
            pose_key=np.fromiter((X(r.k) for r in recs), dtype=np.int64, count=len(recs)),
            anchor_key=np.fromiter((L(self._anchor_index[r.anchor]) for r in recs), dtype=np.int64, count=len(recs)),
            anchor=np.fromiter((self._anchor_index[r.anchor] for r in recs), dtype=np.int64, count=len(recs)),
            calib=np.fromiter((cindex[self._calib_key(r.anchor)] for r in recs), dtype=np.int64, count=len(recs)))
        g = self._motion_graph()
        v = gtsam.Values()
        for i in range(n_kf):
            v.insert(X(i), gtsam.Pose2(*self._kf_pose[i]))
        for a, j in self._anchor_index.items():
            v.insert(L(j), self._anchor_xy[a])

        def read_state(values):
            P = gtsam.utilities.extractPose2(values)
            A = np.zeros((len(anchors), 2))
            for a, j in self._anchor_index.items():
                A[j] = values.atPoint2(L(j))
            return P, A

        calib0 = np.array([self._calib[ck] for ck in ckeys], dtype=float).reshape(-1, 2).copy()
        deadline = self._refine_deadline()
        full, before = self._full_graph()  # the joint cost, to check the result against
        result, graph, calib, covs, n_outer = alternating_refine(
            g, v, R, calib0, read_state, self._noise, cfg.robust_kernel, cfg.robust_k,
            np.array([1.0, 0.0]), self._hold_cov() if self._calib_held else self._calib_prior_cov(),
            calibrate=cfg.calibrate and not self._calib_held,
            max_outer=cfg.refine_max_outer, max_iterations=cfg.refine_max_iterations, deadline=deadline)
        self.stats.extra["refine_outer_iterations"] = n_outer
        if deadline is not None and time.monotonic() >= deadline:
            self.stats.extra["refine_timed_out"] = True
        if not (np.all(np.isfinite(calib)) and np.all(calib[:, 0] > 0)):
            return
        for ck, c in zip(ckeys, calib):
            result.insert(ck, np.asarray(c, dtype=float))
        if not self._cost_improved(full, before, result) or not self._adopt(result, range(n_kf)):
            return
        for ck, cc in zip(ckeys, covs):
            self._calib_cov[ck] = cc
        try:  # anchors' marginals given the calibration (its own covariance is apart)
            marg = gtsam.Marginals(graph, result)
            for a, j in self._anchor_index.items():
                self._anchor_cov[a] = marg.marginalCovariance(L(j))
        except SOLVER_ERRORS:
            pass
        self._refined = True
        self._publish_anchors()

    def batch_from_dead_reckoning(self) -> Trajectory:
        """For comparison (scripts/bench_smoother.py): the same factors solved in one batch
        Levenberg-Marquardt from dead-reckoned keyframes and the anchors' initial
        multilateration, as a batch solver without the smoother would start. Leaves the
        smoother's own estimate untouched."""
        if not self._history:
            return self.final_trajectory()
        saved = (self._kf_pose.copy(), dict(self._anchor_xy), dict(self._calib))
        try:
            pose = self._start.copy()
            self._kf_pose[0] = pose
            for rec in self._betweens:
                self._kf_pose[rec.j] = compose(self._kf_pose[rec.i], rec.rel)
            self._anchor_xy.update(self._anchor_first)
            self._calib = {ck: np.array([1.0, 0.0]) for ck in self._calib}
            self._calib_out = None
            graph, values = self._full_graph()
            result = levenberg_marquardt(graph, values, self.cfg.refine_max_iterations)
            self._adopt(result, range(len(self._kf_pose)))
            return self.final_trajectory()
        finally:
            self._kf_pose, self._anchor_xy, self._calib = saved
            self._calib_out = None
            self._publish_anchors()

    # ------------------------------------------------------------------ public extras
    def calibration(self) -> RangeCalibration:
        if self._calib_out is None:  # cached: estimate() asks after every odometry event
            self._calib_out = self._calibration()
        return self._calib_out

    def _calibration(self) -> RangeCalibration:
        g = self._calib.get(C(0), np.array([1.0, 0.0]))
        per = {}
        if self.cfg.per_anchor_calibration:
            per = {a: (float(self._calib[C(j + 1)][0]), float(self._calib[C(j + 1)][1]))
                   for a, j in self._anchor_index.items() if C(j + 1) in self._calib}
        return RangeCalibration(scale=float(g[0]), offset=float(g[1]), per_anchor=per)

    # ------------------------------------------------------------------ start from ranges
    def _hold(self, ev: Event) -> None:
        if self._held and ev.t < self._held[-1].t:
            self.stats.events_dropped += 1
            return
        self._held.append(ev)
        fix = self._finder.add(ev) if isinstance(ev, RangeEvent) else None
        if fix is not None and np.all(np.isfinite(fix.xy)) and np.all(np.isfinite(fix.cov)):
            self.stats.extra["start_fix"] = {"xy": [float(v) for v in fix.xy], "rms_residual_m": float(fix.rms_residual_m),
                                             "n_anchors": int(fix.n_anchors), "after_s": float(ev.t - self._held[0].t)}
            self._begin(fix.xy, np.asarray(fix.cov, dtype=float))
        elif ev.t - self._held[0].t > self.cfg.start_max_wait_s:
            self._begin_without_fix()

    def _begin_without_fix(self) -> None:
        """No fix in time (anchors out of reach, on one line): start at the anchors' centroid
        with a prior as wide as their spread; the ranges place the robot from there."""
        xy = np.array([[a.x, a.y] for a in self._known.values()])
        spread = max(float(np.max(np.linalg.norm(xy - xy.mean(axis=0), axis=1))), 1.0)
        self.stats.extra["start_fix"] = None
        self._begin(xy.mean(axis=0), np.eye(2) * spread ** 2)

    def _begin(self, xy, cov) -> None:
        floor = self.cfg.first_pose_sigma_xy ** 2
        self._start = np.array([float(xy[0]), float(xy[1]), 0.0])
        self._first_cov = np.zeros((3, 3))
        self._first_cov[:2, :2] = 0.5 * (cov + cov.T) + np.eye(2) * floor
        self._first_cov[2, 2] = self.cfg.start_heading_sigma ** 2
        self._finder = None
        held, self._held = self._held, []
        for ev in held:
            self.process(ev)

    def _find_heading(self, final: bool = True) -> None:
        """The start-up window was dead-reckoned with heading 0 from the fixed position: the
        heading that best explains its ranges to known anchors (a robust grid search, then
        finer), applied as a rotation of the window about the start."""
        known = [r for r in self._ranges if r.anchor in self._known]
        self._heading_known = final
        if len(known) < 3:
            return
        P = self._kf_pose.array()
        k = np.array([r.k for r in known])
        off = np.array([r.offset for r in known])
        z = np.array([r.z for r in known])
        A = np.array([[self._known[r.anchor].x, self._known[r.anchor].y] for r in known])
        s0 = self._start[:2]
        rel = P[k, :2] - s0

        def cost(dth):
            c, s_ = math.cos(dth), math.sin(dth)
            th = P[k, 2] + dth
            px = s0[0] + c * rel[:, 0] - s_ * rel[:, 1] + np.cos(th) * off[:, 0] - np.sin(th) * off[:, 1]
            py = s0[1] + s_ * rel[:, 0] + c * rel[:, 1] + np.sin(th) * off[:, 0] + np.cos(th) * off[:, 1]
            r = np.hypot(px - A[:, 0], py - A[:, 1]) - z
            return float(np.sum(np.log1p((r / self.cfg.range_sigma) ** 2)))  # Cauchy: outliers bounded

        grid = np.linspace(-math.pi, math.pi, 72, endpoint=False)
        best = min(grid, key=cost)
        best = min(best + np.linspace(-0.1, 0.1, 41), key=cost)
        c, s_ = math.cos(best), math.sin(best)
        Rm = np.array([[c, -s_], [s_, c]])
        P[:, :2] = s0 + (P[:, :2] - s0) @ Rm.T
        P[:, 2] = (P[:, 2] + best + math.pi) % (2 * math.pi) - math.pi
        self._start[2] = P[0, 2]
        for a in self._anchor_index:  # anchors fixed from the window's dead reckoning turn with it
            if a not in self._known:
                self._anchor_xy[a] = s0 + Rm @ (self._anchor_xy[a] - s0)
                self._anchor_first[a] = self._anchor_xy[a].copy()
                if a in self._anchor_cov:
                    self._anchor_cov[a] = Rm @ self._anchor_cov[a] @ Rm.T
        if hasattr(self._init, "transform_positions"):
            self._init.transform_positions(lambda xy: s0 + (xy - s0) @ Rm.T)
        self.stats.extra["start_heading"] = float(self._start[2])

    # ------------------------------------------------------------------ events
    def _on_odometry(self, ev: OdometryEvent) -> None:
        if not self._kf_pose:
            self._first_keyframe(ev.t)
            self._t_odo = ev.t
            return
        t_prev = self._t_odo if self._t_odo is not None else self._kf_t[-1]
        dt = ev.t - t_prev
        for r in self._pending:
            f = (r.t - t_prev) / dt if dt > 0 else 1.0
            rel = interpolate_relative(self._inc.pose, ev.distance, ev.dheading, f)
            self._attach(r, rel, self._inc.cov)
        self._pending.clear()
        self._inc.add(odometry_step(ev.distance, ev.dheading), self._motion.step_cov(ev.distance, ev.dheading))
        self._t_odo = ev.t
        self._track_t.append(ev.t)
        self._track_k.append(len(self._kf_pose) - 1)
        self._track_rel.append(self._inc.pose)
        if ev.t - self._kf_t[-1] >= self.cfg.keyframe_s or self._inc.distance >= self.cfg.keyframe_m:
            self._new_keyframe(ev.t)

    def _on_range(self, ev: RangeEvent) -> None:
        if self._t_odo is None and not self._range_only:
            if ev.t - self._t0 >= self.cfg.no_odometry_after_s:
                self._range_only = True  # no odometry in this stream: random-walk poses
        if self._range_only:
            self._on_range_without_odometry(ev)
            return
        self._pending.append(ev)
        self._flush_pending(force=False)

    def _on_range_without_odometry(self, ev: RangeEvent) -> None:
        if not self._kf_pose:
            self._first_keyframe(ev.t)
        elif ev.t - self._kf_t[-1] >= self.cfg.keyframe_s:
            dt = ev.t - self._kf_t[-1]
            q = self.cfg.random_walk_sigma ** 2 * dt
            self._inc.cov = np.diag([q, q, 0.1 ** 2 * dt])
            self._new_keyframe(ev.t)
            self._track_t.append(ev.t)
            self._track_k.append(len(self._kf_pose) - 1)
            self._track_rel.append((0.0, 0.0, 0.0))
        for r in self._pending + [ev]:
            self._attach(r, self._inc.pose, self._inc.cov)
        self._pending.clear()

    def _flush_pending(self, force: bool) -> None:
        """Ranges waiting for odometry that stopped coming hang on the last pose as is."""
        if not self._pending or not self._kf_pose:
            if force:
                self._pending.clear()
            return
        t_odo = self._t_odo if self._t_odo is not None else self._kf_t[-1]
        if force or self._pending[-1].t - t_odo > self.cfg.no_odometry_after_s:
            for r in self._pending:
                self._attach(r, self._inc.pose, self._inc.cov)
            self._pending.clear()

    # ------------------------------------------------------------------ keyframes
    def _first_keyframe(self, t: float) -> None:
        self._kf_t.append(t)
        self._kf_pose.append(self._start.copy())
        self._inc = Increment()
        for a in self._known.values():
            self._enter_anchor(a.id, np.array([a.x, a.y]), np.eye(2) * max(a.sigma, 1e-3) ** 2, prior=True)

    def _new_keyframe(self, t: float) -> None:
        i = len(self._kf_pose)
        rel, cov = self._inc.pose.copy(), self._inc.cov.copy()
        cov = cov + np.eye(3) * self.cfg.odom_sigma_floor ** 2
        self._kf_t.append(t)
        self._kf_pose.append(compose(self._kf_pose[-1], rel))
        rec = BetweenRecord(i - 1, i, rel, cov)
        self._between_rel.append(rel)
        if self._history or self._phase == "startup":
            self._betweens.append(rec)
        if self._phase != "startup":
            self._win_betweens.append(rec)
        # Predicted covariance of the new keyframe; a real marginal replaces it every
        # cov_every updates (estimate() stays cheap).
        base = self._kf_cov if self._kf_cov is not None else self._startup_cov()
        J = adjoint_inverse(rel)
        self._kf_cov = J @ base @ J.T + cov
        if self._phase == "startup":
            self._startup_m += self._inc.distance
        self._inc = Increment()
        self.stats.extra["keyframes"] = i + 1
        if self._phase == "startup":
            self._try_anchors()
            self._start_incremental(force=False)
            return
        self._new["graph"].add(between(rec))
        self._new["values"].insert(X(i), gtsam.Pose2(*self._kf_pose[-1]))
        self._new["stamps"][X(i)] = t
        self._try_anchors()
        self._update()

    # ------------------------------------------------------------------ ranges
    def _attach(self, ev: RangeEvent, rel: np.ndarray, rel_cov: np.ndarray) -> None:
        k = len(self._kf_pose) - 1
        sigma = ev.sigma if ev.sigma else self.cfg.range_sigma
        sigma_eff = math.sqrt(sigma ** 2 + 0.5 * (rel_cov[0, 0] + rel_cov[1, 1]))
        rec = RangeRecord(k, ev.anchor, np.array(rel[:2]), float(ev.range), sigma_eff, float(ev.t))
        if ev.anchor not in self._anchor_index:
            xy = compose(self._kf_pose[k], rel)[:2]
            self._init.add(ev.anchor, xy, ev.range, ev.t)
            buf = self._buffer.setdefault(ev.anchor, [])
            buf.append(rec)
            if not self._history and self._phase != "startup" and buf[0].k < self._window_lo:
                # Ranges on marginalised keyframes could only serve refine: not kept.
                self._buffer[ev.anchor] = [r for r in buf if r.k >= self._window_lo]
            return
        if self._phase == "startup":
            self._ranges.append(rec)
            self.stats.ranges_used += 1
            return
        ok = self._gate(rec)
        if self.cfg.anchor_recheck and ev.anchor not in self._known:
            self._watch(rec, ok)
        if not ok:
            self.stats.ranges_rejected += 1
            return
        self._add_range(rec)

    def _gate(self, rec: RangeRecord) -> bool:
        """Innovation gate against the current estimate (cached marginals, so cheap)."""
        a = rec.anchor
        if rec.t - self._anchor_since.get(a, rec.t) < self.cfg.gate_after_s:
            return True
        p = compose(self._kf_pose[rec.k], np.array([rec.offset[0], rec.offset[1], 0.0]))
        s, b = self._calib[self._calib_key(a)]
        y = rec.z - (s * math.hypot(p[0] - self._anchor_xy[a][0], p[1] - self._anchor_xy[a][1]) + b)
        P = self._kf_cov if self._kf_cov is not None else _DEFAULT_WINDOW_POSE_COV
        Pa = self._anchor_cov.get(a, np.eye(2))
        S = rec.sigma ** 2 + s * s * 0.5 * (P[0, 0] + P[1, 1] + Pa[0, 0] + Pa[1, 1])
        if abs(y) <= self.cfg.gate_sigma * math.sqrt(S):
            self._rejects_in_row[a] = 0
            return True
        n = self._rejects_in_row.get(a, 0) + 1
        self._rejects_in_row[a] = n
        if n >= _LOCKOUT:  # a run of rejections means the estimate, not the ranges, is off
            self._rejects_in_row[a] = 0
            self.stats.extra["gate_lockouts"] = self.stats.extra.get("gate_lockouts", 0) + 1
            return True
        return False

    # ------------------------------------------------------------------ anchor re-check
    def _watch(self, rec: RangeRecord, accepted: bool) -> None:
        n = max(int(self.cfg.recheck_window), 8)
        q = self._recent.get(rec.anchor)
        if q is None:
            q = self._recent[rec.anchor] = deque(maxlen=n)
        q.append((rec, accepted))
        ev = self._evidence.get(rec.anchor)
        if ev is None:
            ev = self._evidence[rec.anchor] = deque(maxlen=max(int(self.cfg.recheck_evidence), n))
        ev.append(rec)
        if len(q) < n or accepted:
            return
        if self._rejected_fraction(rec.anchor) < self.cfg.recheck_reject_fraction:
            return
        # Many anchors rejected at once: the trajectory is off, not one anchor; a fresh fit
        # over a wrong path would not help.
        bad = sum(self._rejected_fraction(a) >= self.cfg.recheck_reject_fraction for a in self._recent)
        if bad > 1 and 2 * bad >= len(self._anchor_index):
            return
        self._recheck(rec.anchor)

    def _rejected_fraction(self, a: str) -> float:
        q = self._recent.get(a)
        n = max(int(self.cfg.recheck_window), 8)
        if not q or len(q) < n:
            return 0.0
        return sum(1 for _, ok in q if not ok) / len(q)

    def _recheck(self, a: str) -> None:
        """Re-test anchor ``a`` against a fresh robust multilateration over its latest
        ranges at the current smoothed positions (ranges corrected by the current
        calibration). When the fresh fit explains them clearly better (the initialiser's
        likelihood-ratio test) and lies elsewhere, the anchor is re-initialised there and
        the window rebuilt around it (a wrong start, e.g. a mirror image fixed from a nearly
        straight path, is repaired once the path has bent)."""
        self._recent[a].clear()  # the next test needs a fresh run of rejections
        recs = list(self._evidence[a])
        P = self._kf_pose.array()
        k = np.array([r.k for r in recs])
        off = np.array([r.offset for r in recs])
        th = P[k, 2]
        pos = np.column_stack([P[k, 0] + np.cos(th) * off[:, 0] - np.sin(th) * off[:, 1],
                               P[k, 1] + np.sin(th) * off[:, 0] + np.cos(th) * off[:, 1]])
        sc, b = self._calib[self._calib_key(a)]
        if not sc > 0:
            return
        r = np.maximum((np.array([x.z for x in recs]) - b) / sc, 0.0)
        self.stats.extra["anchor_rechecks"] = self.stats.extra.get("anchor_rechecks", 0) + 1
        scale = self.cfg.range_sigma
        hyps = multilaterate(pos, r, scale)
        if not hyps:
            return
        h = hyps[0]
        cur = self._anchor_xy[a]
        f_cur = np.linalg.norm(pos - cur, axis=1) - r
        c_cur = float(robust_cost(f_cur, scale))
        s2 = max(scale ** 2, h.rms_residual_m ** 2)
        moved = float(np.linalg.norm(h.xy - cur))
        # Outliers (NLOS) make a correct anchor lose some ranges, never most: move only when
        # most ranges miss the current anchor while a well-fixed fresh fit explains them.
        cur_inliers = float(np.mean(np.abs(f_cur) <= 3.0 * scale))
        if not (cur_inliers < 0.5 and h.inlier_fraction >= 0.6 and h.sigma_max_m <= 1.0
                and 2.0 * (c_cur - h.cost) / s2 > self.cfg.recheck_chi2 and moved > 3.0 * scale
                and np.all(np.isfinite(h.xy)) and np.all(np.isfinite(h.cov))):
            return
        self._anchor_xy[a] = np.asarray(h.xy, dtype=float).copy()
        self._anchor_cov[a] = 4.0 * np.asarray(h.cov) + np.eye(2) * max(moved, self.cfg.anchor_init_sigma_floor) ** 2
        self._anchor_since[a] = self._t_last if self._t_last is not None else self._kf_t[-1]
        self._rejects_in_row[a] = 0
        self.stats.extra["anchors_reinitialised"] = self.stats.extra.get("anchors_reinitialised", 0) + 1
        self._publish_anchors()
        # Rebuild the window from the estimate with the anchor moved (the recovery path; not
        # counted as a solver recovery). What was queued for the next update is in the
        # window's records, so the rebuild holds it: the queue starts empty.
        self._new = self._fresh_batch()
        self._recover(counted=False)

    def _add_range(self, rec: RangeRecord) -> None:
        if self._history:
            self._ranges.append(rec)
        self._win_ranges.append(rec)
        self._n_ranges += 1
        self.stats.ranges_used += 1
        self._new["graph"].add(range_factor(rec, self._anchor_index[rec.anchor],
                                            self._calib_key(rec.anchor), self._noise))

    # ------------------------------------------------------------------ anchors
    def _calib_key(self, anchor: str) -> int:
        return C(self._anchor_index[anchor] + 1) if self.cfg.per_anchor_calibration else C(0)

    def _enter_anchor(self, a: str, xy, cov, prior: bool) -> None:
        j = len(self._anchor_index)
        self._anchor_index[a] = j
        self._anchor_xy[a] = np.asarray(xy, dtype=float).copy()
        self._anchor_first[a] = self._anchor_xy[a].copy()
        self._anchor_cov[a] = np.asarray(cov, dtype=float).copy()
        self._anchor_since[a] = self._t_last if self._t_last is not None else (self._kf_t[-1] if self._kf_t else 0.0)
        if prior:
            self._anchor_prior[a] = (self._anchor_xy[a].copy(), self._anchor_cov[a].copy())
        ck = self._calib_key(a)
        new_calib = ck not in self._calib
        self._calib_out = None
        if new_calib:
            self._calib[ck] = np.array([1.0, 0.0])
            self._calib_cov[ck] = self._calib_prior_cov()
        self.stats.extra["anchors_initialised"] = len(self._anchor_index)
        self._publish_anchors()
        if self._phase == "startup":
            return
        # Incremental phase: the anchor joins the window with its buffered ranges that still
        # hang on window keyframes, and a prior from the initialiser (it holds information
        # from ranges on keyframes already marginalised).
        g, v = self._new["graph"], self._new["values"]
        v.insert(L(j), self._anchor_xy[a])
        self._new["stamps"][L(j)] = self._kf_t[-1]
        g.add(F.anchor_prior(L(j), self._anchor_xy[a], self._anchor_cov[a]))
        if not prior:
            self._anchor_prior[a] = (self._anchor_xy[a].copy(), self._anchor_cov[a].copy())
        if new_calib:
            v.insert(ck, self._calib[ck])
            self._new["stamps"][ck] = self._kf_t[-1]
            g.add(F.calib_prior(ck, np.array([1.0, 0.0]), self._calib_prior_cov()))
        for rec in self._buffer.pop(a, []):
            if rec.k >= self._window_lo:
                self._add_range(rec)
            elif self._history:
                self._refine_only.append(rec)

    def _try_anchors(self) -> None:
        for a in list(self._buffer):
            if a in self._anchor_index:
                continue
            res = self._init.try_initialize(a)
            if res is None or res.ambiguous:
                continue
            if not (np.all(np.isfinite(res.xy)) and np.all(np.isfinite(res.cov))):
                continue
            floor = self.cfg.anchor_init_sigma_floor ** 2
            # Inflate: the initialiser fits uncalibrated ranges, so its covariance is optimistic.
            cov = 4.0 * np.asarray(res.cov) + np.eye(2) * floor
            self._enter_anchor(a, res.xy, cov, prior=False)

    def _calib_prior_cov(self) -> np.ndarray:
        if not self.cfg.calibrate:
            return np.diag([1e-8, 1e-8])
        return np.diag([self.cfg.scale_prior_sigma ** 2, self.cfg.offset_prior_sigma ** 2])

    def _publish_anchors(self) -> None:
        # A new dict each time: estimates already handed out must not change under the caller.
        self._anchors_out = {a: AnchorEstimate(self._anchor_xy[a].copy(),
                                               None if a not in self._anchor_cov else self._anchor_cov[a].copy())
                             for a in self._anchor_index}

    # ------------------------------------------------------------------ start-up batch
    def _start_incremental(self, force: bool) -> None:
        n = len(self._anchor_index)
        waited = self._kf_t[-1] - self._kf_t[0]
        ready = (n >= self.cfg.init_min_anchors or (n >= 1 and waited >= self.cfg.init_max_wait_s)
                 or waited >= 2 * self.cfg.init_max_wait_s or (force and len(self._kf_pose) > 1))
        if not ready:
            return
        if not self._heading_known and not self._range_only:
            if self._startup_m < self.cfg.start_heading_after_m and not force:
                # Not yet enough motion to trust the heading; a provisional one from the
                # first half metre keeps the online estimate headed the right way meanwhile.
                if self._startup_m >= 0.5:
                    self._find_heading(final=False)
                return
            self._find_heading()
        # Buffered ranges of the initialised anchors join the batch.
        for a in list(self._anchor_index):
            for rec in self._buffer.pop(a, []):
                self._ranges.append(rec)
                self.stats.ranges_used += 1
        self._calib_held = not self._calib_observable()
        self.stats.extra["calibration_held_at_startup"] = self._calib_held
        graph, values = self._full_graph()
        try:
            self._adopt(self._startup_batch(graph, values), range(len(self._kf_pose)))
        except SOLVER_ERRORS as e:
            self._internal_error(e)
        self._phase = "incremental"
        self.stats.extra["startup_s"] = float(waited)
        # From now on the window's records serve recovery; the log's only refine.
        self._win_betweens = deque(self._betweens)
        self._win_ranges = deque(self._ranges)
        self._n_ranges = len(self._ranges)
        if not self._history:
            self._betweens, self._ranges = [], []
        t_now = self._kf_t[-1]
        stamps = {X(i): self._kf_t[i] for i in range(len(self._kf_pose))}
        values = self._current_values(range(len(self._kf_pose)))
        for k in values.keys():
            if k not in stamps:
                stamps[k] = t_now
        self._isam = self._make_smoother()
        try:
            self._solver_update(graph, values, stamps)
            self._note_hold_slots(len(self._calib) if self._calib_held else 0)
            self._read_estimate()
            self._good_ranges = self._n_ranges
        except SOLVER_ERRORS as e:
            self._internal_error(e)
            self._recover()
        self._update_marginals(anchors=True)
        # Anchors first seen from now on are multilaterated on calibrated ranges.
        cal = self._calib.get(C(0))
        if cal is not None and hasattr(self._init, "set_calibration"):
            self._init.set_calibration(float(cal[0]), float(cal[1]))

    def _startup_batch(self, graph, values) -> gtsam.Values:
        """The start-up batch, from the initialiser's anchors and, with the range offset
        free, also from anchors multilaterated on ranges corrected by other offsets
        (``startup_offset_starts`` prior sigmas): the initialiser fits uncorrected ranges,
        and an offset of a few tenths of a metre pushes every anchor out (or in) so far that
        the batch settles in a neighbouring basin (wrong-signed offset, scale < 1, anchors
        metres off: sweep F2). The lowest joint robust cost wins; no ground truth involved."""
        best = levenberg_marquardt(graph, values, self.cfg.refine_max_iterations)
        best_cost = graph.error(best)
        unknown = [a for a in self._anchor_index if a not in self._known]
        if not (self.cfg.calibrate and not self._calib_held and unknown and self._calib):
            return best
        tried = []
        for f in self.cfg.startup_offset_starts:
            b0 = float(f) * self.cfg.offset_prior_sigma
            v = gtsam.Values(values)
            for a in unknown:
                _, xy, r = self._init.batch(a)
                hyps = multilaterate(xy, np.maximum(r - b0, 0.0), self.cfg.range_sigma) if len(r) else []
                if not hyps:
                    break
                v.update(L(self._anchor_index[a]), np.asarray(hyps[0].xy, dtype=float))
            else:
                for ck in self._calib:
                    v.update(ck, np.array([1.0, b0]))
                try:
                    res = levenberg_marquardt(graph, v, self.cfg.refine_max_iterations)
                except SOLVER_ERRORS:
                    continue
                cost = graph.error(res)
                tried.append((b0, float(cost)))
                if math.isfinite(cost) and cost < best_cost * (1.0 - 1e-6):  # not a rounding tie
                    best, best_cost = res, cost
        self.stats.extra["startup_offset_starts"] = tried
        return best

    def _motion_graph(self) -> gtsam.NonlinearFactorGraph:
        """The gauge prior, every odometry factor and the known anchors' priors: the part of
        the whole-log graph that has no range in it."""
        g = gtsam.NonlinearFactorGraph()
        g.add(F.pose_prior(X(0), self._start, self._first_cov))
        for rec in self._betweens:
            g.add(between(rec))
        for a, (xy, cov) in self._anchor_prior.items():
            if a in self._known:
                g.add(F.anchor_prior(L(self._anchor_index[a]), xy, cov))
        return g

    def _full_graph(self, first: int = 0):
        """Every recorded factor (from keyframe ``first`` on) and the current values."""
        g = self._motion_graph()
        for ck in self._calib:
            g.add(F.calib_prior(ck, np.array([1.0, 0.0]), self._calib_prior_cov()))
        for rec in self._ranges + self._refine_only:
            g.add(range_factor(rec, self._anchor_index[rec.anchor], self._calib_key(rec.anchor), self._noise))
        self._add_hold(g)  # last: the incremental solver's slots of these are the last ones
        return g, self._current_values(range(len(self._kf_pose)))

    # ------------------------------------------------------------------ calibration hold
    def _path_straightness(self) -> float:
        P = self._kf_pose.array()[:, :2]
        return path_axis(P)[2] if len(P) >= 3 else 0.0

    def _calib_observable(self) -> bool:
        thr = self.cfg.calib_free_straightness
        return not (self.cfg.calibrate and thr > 0) or self._path_straightness() >= thr

    def _hold_cov(self) -> np.ndarray:
        return np.eye(2) * self.cfg.calib_hold_sigma ** 2

    def _add_hold(self, g) -> int:
        """Hold factors (one per calibration variable) appended to ``g`` while held."""
        if not self._calib_held:
            return 0
        for ck in self._calib:
            g.add(F.calib_prior(ck, np.array([1.0, 0.0]), self._hold_cov()))
        return len(self._calib)

    def _note_hold_slots(self, n_hold: int) -> None:
        if n_hold:
            idx = list(self._isam.getISAM2Result().getNewFactorsIndices())
            self._hold_idx = [int(i) for i in idx[-n_hold:]]

    def _current_values(self, kf_indices) -> gtsam.Values:
        v = gtsam.Values()
        for i in kf_indices:
            v.insert(X(i), gtsam.Pose2(*self._kf_pose[i]))
        for a, j in self._anchor_index.items():
            v.insert(L(j), self._anchor_xy[a])
        for ck, c in self._calib.items():
            v.insert(ck, c)
        return v

    def _adopt(self, values: gtsam.Values, kf_indices) -> bool:
        """Take poses, anchors and calibration from a solve, all or nothing: a solve with
        any non-finite value is refused (an estimator never emits NaN)."""
        block = None
        if isinstance(kf_indices, range) and kf_indices.step == 1 and len(kf_indices):
            # One call for the whole window: the Values hold exactly these keyframes, in key
            # order, when the first and last exist and the count matches.
            P = gtsam.utilities.extractPose2(values)
            if (len(P) == len(kf_indices) and values.exists(X(kf_indices.start))
                    and values.exists(X(kf_indices.stop - 1))):
                block = P
        poses = {}
        if block is None:
            for i in kf_indices:
                k = X(i)
                if values.exists(k):
                    p = values.atPose2(k)
                    poses[i] = (p.x(), p.y(), p.theta())
        anchors = {a: values.atPoint2(L(j)) for a, j in self._anchor_index.items() if values.exists(L(j))}
        calib = {ck: values.atVector(ck) for ck in self._calib if values.exists(ck)}
        flat = [v for p in poses.values() for v in p] + [float(v) for a in anchors.values() for v in a] \
            + [float(v) for c in calib.values() for v in c]
        if not all(math.isfinite(v) for v in flat) or (block is not None and not np.isfinite(block).all()):
            return False
        if block is not None:
            self._kf_pose.array()[kf_indices.start:kf_indices.stop] = block
        for i, p in poses.items():
            self._kf_pose[i] = p
        for a, xy in anchors.items():
            self._anchor_xy[a] = np.asarray(xy, dtype=float)
        for ck, c in calib.items():
            self._calib[ck] = np.asarray(c, dtype=float)
        self._calib_out = None
        self._publish_anchors()
        return True

    # ------------------------------------------------------------------ incremental solver
    @staticmethod
    def _fresh_batch() -> dict:
        return {"graph": gtsam.NonlinearFactorGraph(), "values": gtsam.Values(), "stamps": {}}

    def _make_smoother(self):
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        p.relinearizeSkip = self.cfg.relinearize_skip
        p.findUnusedFactorSlots = True  # keeps factor indices bounded as the window slides
        return gtsam.IncrementalFixedLagSmoother(self._lag, p)

    def _solver_update(self, graph, values, stamps) -> None:
        """The one call into the incremental solver (a seam for failure-injection tests)."""
        remove, self._remove_next = self._remove_next, []
        if remove:
            self._isam.update(graph, values, stamps, remove)
        else:
            self._isam.update(graph, values, stamps)

    def _update(self) -> None:
        batch, self._new = self._new, self._fresh_batch()
        t_now = self._kf_t[-1]
        stamps = batch["stamps"]
        for a, j in self._anchor_index.items():  # re-stamp: anchors never leave the window
            stamps[L(j)] = t_now
        for ck in self._calib:
            stamps[ck] = t_now
        if self._isam is None:
            self._recover()
            return
        release = (self._calib_held and self.stats.extra["updates"] % max(self.cfg.cov_every, 1) == 0
                   and self._calib_observable())
        if release:  # the path has bent: the calibration is free from here on
            self._remove_next = list(self._hold_idx)
        try:
            self._solver_update(batch["graph"], batch["values"], stamps)
            if release:
                self._calib_held, self._hold_idx = False, []
                self.stats.extra["calibration_released_at_s"] = float(t_now - self._kf_t[0])
            self._read_estimate()
            self._good_ranges = self._n_ranges
        except SOLVER_ERRORS as e:
            self._internal_error(e, counted=False)
            self._recover()
        self.stats.extra["updates"] += 1
        if self.stats.extra["updates"] % max(self.cfg.cov_every, 1) == 0:
            self._update_marginals(anchors=True)

    def _read_estimate(self) -> None:
        est = self._isam.calculateEstimate()
        n = len(self._kf_pose)
        while self._window_lo < n - 1 and not est.exists(X(self._window_lo)):
            self._window_lo += 1
        # Records on marginalised keyframes leave the window's lists.
        wb, wr, lo = self._win_betweens, self._win_ranges, self._window_lo
        while wb and wb[0].i < lo:
            wb.popleft()
        while wr and wr[0].k < lo:
            wr.popleft()
        if not self._adopt(est, range(self._window_lo, n)):
            raise RuntimeError("the smoother's estimate is not finite")

    def _update_marginals(self, anchors: bool) -> None:
        if self._isam is None:
            return
        try:
            k = len(self._kf_pose) - 1
            cov = self._isam.marginalCovariance(X(k))
            if np.all(np.isfinite(cov)):
                self._kf_cov, self._kf_cov_index = cov, k
            if anchors:
                for a, j in self._anchor_index.items():
                    ca = self._isam.marginalCovariance(L(j))
                    if np.all(np.isfinite(ca)):
                        self._anchor_cov[a] = ca
                for ck in self._calib:
                    cc = self._isam.marginalCovariance(ck)
                    if np.all(np.isfinite(cc)):
                        self._calib_cov[ck] = cc
                self._publish_anchors()
        except SOLVER_ERRORS:
            pass  # a marginal is a report, not the estimate: keep the cached one

    def _recover(self, counted: bool = True) -> None:
        """Re-initialise the window from the last good estimate: a fresh smoother holding the
        window's keyframes, anchors and calibration, priors summarising what had been
        marginalised (cached marginals), and the recorded factors among them. If that fails
        too, the newest ranges are dropped; then only priors at the last estimate remain."""
        if counted:
            self.stats.solver_recoveries += 1
        n = len(self._kf_pose)
        t_now = self._kf_t[-1]
        lo = self._window_lo
        while lo < n - 1 and self._kf_t[lo] < t_now - self._lag:
            lo += 1
        for attempt in range(3):
            lo_try = lo if attempt < 2 else n - 1
            g = gtsam.NonlinearFactorGraph()
            g.add(F.pose_prior(X(lo_try), self._kf_pose[lo_try], _DEFAULT_WINDOW_POSE_COV if lo_try else
                               self._first_cov))
            for a, j in self._anchor_index.items():
                g.add(F.anchor_prior(L(j), self._anchor_xy[a], self._anchor_cov.get(a, np.eye(2)) + np.eye(2) * 1e-4))
            for ck in self._calib:
                g.add(F.calib_prior(ck, self._calib[ck], self._calib_prior_cov() if self._calib_held
                                    else self._calib_cov.get(ck, self._calib_prior_cov())))
            if attempt < 2:
                for rec in self._win_betweens:
                    if rec.i >= lo_try:
                        g.add(between(rec))
                ranges = list(self._win_ranges)
                if attempt == 1:  # without the ranges added since the last good update
                    ranges = ranges[:max(len(ranges) - (self._n_ranges - self._good_ranges), 0)]
                for rec in ranges:
                    if rec.k >= lo_try:
                        g.add(range_factor(rec, self._anchor_index[rec.anchor], self._calib_key(rec.anchor), self._noise))
            values = self._current_values(range(lo_try, n))
            stamps = {X(i): self._kf_t[i] for i in range(lo_try, n)}
            for k in values.keys():
                stamps.setdefault(k, t_now)
            n_hold = self._add_hold(g)
            self._remove_next = []
            self._isam = self._make_smoother()
            try:
                self._solver_update(g, values, stamps)
                self._note_hold_slots(n_hold)
                self._window_lo = lo_try
                self._read_estimate()
                self._good_ranges = self._n_ranges
                return
            except SOLVER_ERRORS as e:
                self._internal_error(e, counted=False)
        self._isam = None  # give up on the window; the next keyframe builds a fresh one

    # ------------------------------------------------------------------ helpers
    def _startup_cov(self) -> np.ndarray:
        return self._first_cov

    def _internal_error(self, e: Exception, counted: bool = True) -> None:
        key = "solver_errors" if not counted else "internal_errors"
        self.stats.extra[key] = self.stats.extra.get(key, 0) + 1
        msgs = self.stats.extra.setdefault("error_messages", [])
        if len(msgs) < 5:
            msgs.append(f"{type(e).__name__}: {e}"[:300])
