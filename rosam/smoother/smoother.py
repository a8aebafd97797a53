"""The sliding-window iSAM2 range-only SLAM smoother (the ``rosam`` estimator): a facade over
parts with one job each.

  intake      the event guard here, then ``Track`` (track.py): keyframes, odometry composed
              between them, each range placed on a keyframe at its own time
  start-up    ``StartHold`` (no start pose: held until the ranges fix it), ``Startup``
              (dead-reckoned keyframes until enough anchors are fixed, then one batch) and
              ``CalibrationHold`` (startup.py)
  window      ``Window`` (window.py): one iSAM2 fixed-lag update per keyframe with a range
              (odometry-only keyframes wait), marginals, recovery
  anchors     ``Anchors`` (anchors.py): buffer, entry, gate, re-check
  track       the online pose and the final trajectory (track.py); ``refine`` (refine.py)
              solves the whole log in one batch at the end

Gauge: a prior on the first pose (the start pose given, else the origin) fixes the frame.
Without known anchors ranges observe no global translation or rotation; that prior is all
that fixes them (the metrics align rigidly for that reason). Known anchors, when given, get
priors with their stated sigma and tie the frame to theirs.
"""
from __future__ import annotations

import math

import numpy as np

from rosam.core.estimator import Estimate, EstimatorStats, RangeCalibration
from rosam.core.events import Event
from rosam.core.source import EstimatorContext
from rosam.core.trajectory import Trajectory
from rosam.core.validate import usable

from .anchors import Anchors
from .config import SmootherConfig
from .graph import C, BetweenRecord, Log, RangeFactors, robot_range
from .range_noise import RangeNoise
from .refine import refine_log
from .startup import CalibrationHold, StartHold, Startup
from .track import Track
from .window import SOLVER_ERRORS, Window


class Smoother:
    name = "rosam"

    def __init__(self, config: SmootherConfig | None = None, context: EstimatorContext | None = None):
        self.cfg = cfg = config or SmootherConfig()
        context = context or EstimatorContext()
        self.stats = EstimatorStats()
        self.stats.extra.update(keyframes=0, updates=0, anchors_initialised=0, internal_errors=0)
        known = {a.id: a for a in context.known_anchors}
        start = np.array(context.start_pose if context.start_pose else (0.0, 0.0, 0.0), dtype=float)
        noise = RangeNoise(cfg.range, self.stats)  # taken from the data: the track reads it
        self.track = self._new_track(noise, start, self.first_pose_cov(), spill=not context.finite)
        self.anchors = Anchors(cfg, known, self.stats, noise)
        # Records for refine() only when it can run: a finite source and keep_history. A live
        # (infinite) source keeps only what the window needs, so memory stays flat.
        self.log = Log(bool(cfg.refine.keep_history and context.finite))
        self.ranges = RangeFactors(self.anchors, cfg.range.robust_kernel, cfg.range.robust_k)
        self.hold = CalibrationHold(cfg, self.stats)
        self.window = Window(cfg, self.track, self.anchors, self.ranges, self.hold, self._error, self.stats)
        if not context.finite:
            self.window.scale.reserve()  # live: the scale's bounded rows in memory from the start
        self.start_hold = StartHold(cfg, known, self.stats) if context.start_pose is None and len(known) >= 3 else None
        self.startup = Startup(cfg, self.track, self.anchors, self.log, self.ranges, self.hold, self._error,
                               self.stats, heading_known=self.start_hold is None,
                               check_start=context.start_pose is not None and len(known) >= 3)
        self._t_last: float | None = None
        self._update_due = False
        self.track.on_first_keyframe = lambda t: self.anchors.enter_known(self._now())

    joint = "rosam.smoother.joint:JointSmoother"  # several robots in one window (make_estimator)

    def first_pose_cov(self) -> np.ndarray:
        s = self.cfg.startup
        return np.diag([s.first_pose_sigma_xy ** 2] * 2 + [s.first_pose_sigma_theta ** 2])

    def _new_track(self, noise, start, start_cov, spill: bool):
        """The robot's track (``spill``, live: the final trajectory's rows on disk)."""
        return Track(self.cfg.window, self.cfg.odometry, noise, start, start_cov, spill=spill)

    # ------------------------------------------------------------------ protocol
    def process(self, event: Event) -> None:
        if self._t_last is not None and event.t < self._t_last:
            self.stats.events_dropped += 1
            return
        if not usable(event):  # the runner's stream guard drops these; a direct caller may not
            self.stats.extra["invalid_events"] = self.stats.extra.get("invalid_events", 0) + 1
            return
        try:
            self._route(event)
        except Exception as e:  # noqa: BLE001 - process() must never raise; counted and kept
            self._error(e)

    def _route(self, event: Event) -> None:
        """The event past the guard: held until the start is fixed, else into the track."""
        if self.start_hold is not None:
            self._hold(event)
            return
        for rec in self.track.take(event):
            self._record(rec)
        self._solve_if_due()
        self._t_last = event.t

    def _solve_if_due(self) -> None:
        if self._update_due and self.window.worth_solving():
            self._update_due = False
            self.window.update()
            self.anchors.noise.after_update(self.window.isam, self.anchors, self.track)

    def _record(self, rec) -> None:
        if isinstance(rec, BetweenRecord):
            self._keyframe(rec)
        else:
            self._range(rec)

    def _range(self, rec) -> None:
        an, tr = self.anchors, self.track
        if rec.anchor not in an.index:
            live = not self.log.keep and not self.startup.active
            an.hold(rec, tr.sensor_xy(rec.k, rec.offset), self.window.lo if live else None)
        elif self.startup.active:
            self.log.ranges.append(rec)
            self.stats.ranges_used += 1
        else:
            ok = an.gate(rec, tr.sensor_xy(rec.k, rec.offset), tr.kf_cov)
            if an.watch(rec, ok) and self.window.read_all() is None and an.recheck(rec.anchor, tr, self._now()):
                self.window.rebuild()
            if not ok:
                self.stats.ranges_rejected += 1
                return
            if self.log.keep:
                self.log.ranges.append(rec)
            self.stats.ranges_used += 1
            self.window.add_range(rec)
            self._update_due |= self.track.range_only  # a round's ranges stamped with its keyframe

    def _keyframe(self, rec: BetweenRecord, force: bool = False) -> None:
        self.stats.extra["keyframes"] = rec.j + 1
        if self.log.keep or self.startup.active:
            self.log.betweens.append(rec)
        if self.startup.active:
            for a, xy, cov in self.anchors.fixed() if self.startup.entering else ():
                self.anchors.enter(a, xy, cov, prior=False, t=self._now())
            self._start_window(force)
            return
        self.window.add_keyframe(rec)
        for a, xy, cov in self.anchors.fixed(self.cfg.anchors.max_entries_per_update):
            self._enter(a, xy, cov)
        self._update_due = True  # once the event's records are in: ranges on this keyframe too

    def _enter(self, a: str, xy, cov) -> None:
        """An anchor joins the window with its buffered ranges that still hang on window
        keyframes (older ones only serve refine)."""
        new_calib = self.anchors.enter(a, xy, cov, prior=False, t=self._now())
        self.window.add_anchor(a, new_calib)
        for rec in self.anchors.buffer.pop(a, []):
            if rec.k >= self.window.lo:
                if self.log.keep:
                    self.log.ranges.append(rec)
                self.stats.ranges_used += 1
                self.window.add_range(rec)
            elif self.log.keep:
                self.log.refine_only.append(rec)

    def _start_window(self, force: bool) -> None:
        if not self.startup.ready(force) or not self.startup.batch(force):
            return
        self.window.start(self.log.betweens, self.log.ranges, self.anchors.prior,
                          [(rec, robot_range) for rec in self.log.robot_ranges])
        if not self.log.keep:
            self.log.drop()
        cal = self.anchors.calib.get(C(0))
        if cal is not None:  # anchors first seen from now on are fitted on calibrated ranges
            self.anchors.init.set_calibration(float(cal[0]), float(cal[1]))

    def _hold(self, event: Event) -> None:
        fix = self.start_hold.add(event)
        if fix is not None:
            self._begin(*fix)

    def _begin(self, xy, cov) -> None:
        self.track.start, self.track.start_cov = self.start_hold.gauge(xy, cov)
        held, self.start_hold = self.start_hold.held, None
        for ev in held:
            self.process(ev)

    def _now(self) -> float:
        return self._t_last if self._t_last is not None else (self.track.kf_t[-1] if len(self.track) else 0.0)

    def estimate(self) -> Estimate | None:
        now = self.track.pose_now(self.window.newest_marginal())
        if now is None:
            return None
        return Estimate(t=float(self._t_last), pose=now[0], cov=self._world_cov(now[0], now[1]),
                        anchors=self.anchors.out, calibration=self.calibration(),
                        pending=self.anchors.init.pending(self.anchors.index))

    def _world_cov(self, pose, cov):
        """gtsam's Pose2 marginal is in the body frame (tangent space); ``Estimate.cov`` is
        read in the world frame (ellipses, NEES), so rotate it by the heading. Without
        odometry nothing observes the heading: it is reported as unknown, not as the random
        walk's small variance."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        (xx, xy, xt), (_, yy, yt), (_, _, tt) = cov.tolist()
        # G cov G^T for G = [[c, -s, 0], [s, c, 0], [0, 0, 1]], written out
        wxx = c * (c * xx - s * xy) - s * (c * xy - s * yy)
        wxy = s * (c * xx - s * xy) + c * (c * xy - s * yy)
        wyy = s * (s * xx + c * xy) + c * (s * xy + c * yy)
        wxt, wyt = c * xt - s * yt, s * xt + c * yt
        if self.track.range_only:
            wxt = wyt = 0.0
            tt = math.pi ** 2
        return np.array([[wxx, wxy, wxt], [wxy, wyy, wyt], [wxt, wyt, tt]])

    def finish(self) -> None:
        try:
            if self.start_hold is not None:
                self._begin(*self.start_hold.without_fix())
            self._finish_tracks()
            self._update_due = False
            if self.startup.active:
                if len(self.track):
                    self._start_window(force=True)
            elif self.window.pending():
                self.window.update()
            self.window.read_all()
            self.window.marginals()
            self.stats.extra["pending"] = self.anchors.init.pending(self.anchors.index)
        except Exception as e:  # noqa: BLE001
            self._error(e)

    def _finish_tracks(self) -> None:
        """The ranges still waiting for odometry, and the last keyframe."""
        for rec in self.track.finish(self._t_last):
            self._record(rec)

    def final_trajectory(self) -> Trajectory:
        return self.track.final_trajectory()

    def refine(self) -> Trajectory:
        """One batch over every factor of the log, from the smoother's estimate (refine.py).
        Without history (keep_history off, or an infinite source) there is nothing to solve:
        the final trajectory is returned as is."""
        if not self.log.keep:
            self.stats.extra["refine"] = "skipped: no history kept"
        elif len(self.track) == 0:  # never started (a 36-event capture): no x0 to solve from
            self.stats.extra["refine"] = "skipped: no keyframe"
        else:
            try:
                self.anchors.noise.restate(self.log.all_ranges())
                refine_log(self.cfg, self.track, self.log, self.anchors, self.ranges, self.hold, self.stats,
                           SOLVER_ERRORS, self._error)
            except SOLVER_ERRORS as e:
                self._error(e, solver=True)
        return self.final_trajectory()

    def calibration(self) -> RangeCalibration:
        return self.anchors.calibration()

    def _error(self, e: Exception, solver: bool = False) -> None:
        """An exception caught inside: a solver's (gtsam refusing a system, e.g. an
        IndeterminantLinearSystem; the run goes on from the last good estimate) or any other
        (a defect). Both are counted with their first messages; checks.py warns of each."""
        key = "solver_errors" if solver else "internal_errors"
        self.stats.extra[key] = self.stats.extra.get(key, 0) + 1
        msgs = self.stats.extra.setdefault("solver_error_messages" if solver else "error_messages", [])
        if len(msgs) < 5:
            msgs.append(f"{type(e).__name__}: {e}"[:300])
