"""The reference range-only EKF SLAM: every point of the seed's design, numpy only.

State ``x = [x, y, theta, v, w, (scale, offset), x_a1, y_a1, ...]``: the robot, the range
calibration (global by default, or one pair per anchor next to it) and every anchor that has
joined. This class is the facade: it takes events one at a time under a lock (prediction and
updates must not race, seed) and composes parts with one job each:

- ``filter.KalmanFilter``: public ``x``, ``P``, predict and a scalar Joseph-form update that
  keeps the innovation ``y``, its variance ``S``, the gain and ``nis``;
- ``prediction.Prediction``: odometry increments (full SE(2)) as the control, constant
  velocity between them and without odometry;
- ``anchors.AnchorLifecycle``: known / surveyed / unknown entry, gate resets, re-survey;
- ``range_calibration``, ``rosam.core.range_noise``, ``median``: range calibration in the state, R
  from the innovations, the seed's median pre-filter;
- ``consistency.RangeConsistency``: per-anchor NIS windows against the chi-square; an anchor
  whose ranges persistently disagree with the state is suspended (the EKF leans on odometry);
- ``start.StartHold``: with no start pose, the start from ranges to known anchors;
- ``robot.RobotPart``: what is the robot's own (its block's place in the state, prediction,
  odometry noise factor, median pre-filter, range consistency, trajectory), so that the joint
  EKF of several robots (``joint.JointEKF``) runs these very steps on each robot's part.

Each range is one scalar update, gated on its NIS. It never touches files or ground truth;
``rosam.runner`` feeds it events.
"""
from __future__ import annotations

import math
import threading
from dataclasses import replace

import numpy as np

from rosam.core.estimator import Estimate, EstimatorStats
from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext
from rosam.core.trajectory import Trajectory

from .anchors import AnchorLifecycle
from .config import EKFConfig
from .filter import KalmanFilter
from .models import range_model
from .range_calibration import RangeCalibrationState
from .robot import RobotPart
from .running_sigma import RunningRangeSigma
from .snapshot import AnchorSnapshot
from .start import Start, StartHold, check_record, contradiction_record, judge_start, start_record

MIN_KNOWN_FOR_START = 3  # known anchors that can fix a start position from ranges
CHECK_FIT_EVERY_S = 0.1  # the start check's fixes: at most one per 0.1 s of data


def start_cov(s) -> np.ndarray:
    """The robot block's covariance at a stated start (``StartConfig`` s): the start is the frame."""
    return np.diag([s.sigma_xy ** 2, s.sigma_xy ** 2, s.sigma_theta ** 2, s.sigma_v ** 2, s.sigma_w ** 2])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class EKF:
    name = "ekf"
    joint = "ekf_baseline.joint:JointEKF"  # several robots named before the stream (estimators.make_estimator)

    def __init__(self, config: EKFConfig | None = None, context: EstimatorContext | None = None):
        self.cfg = cfg = config or EKFConfig()
        context = context or EstimatorContext()
        self.stats = EstimatorStats()
        self.stats.extra.update(psd_resets=0)
        self._lock = getattr(self, "_lock", None) or threading.Lock()  # a restart keeps the one held
        start = context.start_pose or (0.0, 0.0, 0.0)
        self.kf = KalmanFilter([start[0], start[1], start[2], 0.0, 0.0], start_cov(cfg.start))
        self.robot = RobotPart(self.kf, cfg, start[2], spill=not context.finite)
        self.calibration = RangeCalibrationState(self.kf, cfg.calibration)
        self.anchors = AnchorLifecycle(self.kf, cfg.anchors, cfg.survey, cfg.gate, cfg.noise.q_other, self.stats,
                                       sigma_floor=cfg.noise.range_sigma_min, reference=cfg.gauge.reference_anchor,
                                       on_join=self.calibration.anchor_joins, on_remove=self._removed,
                                       on_statement=self._statement_hint, range_sigma=self._survey_sigma)
        self.range_sigma = RunningRangeSigma(cfg.noise.range_sigma, cfg.noise.range_sigma_window, cfg.noise.range_sigma_min,
                                              cfg.noise.range_sigma_max, cfg.noise.range_sigma_adaptive)
        # A stated sigma is a prior: the same estimate on innovations over the statement gives
        # the factor between the ranges' real noise and what they state (1 until it is in;
        # survey fits give a first value, _statement_hint), optimistic or pessimistic. (Only
        # an optimistic one was corrected while the odometry's noise was taken at its model's
        # word: a pessimistic model's P left the data's factor of 0.5 over-confident, sim:room
        # 0.039 -> 0.156 m; with the odometry's factor learnt too, 0.048 m.)
        self.stated_factor = RunningRangeSigma(1.0, cfg.noise.range_sigma_window, 1.0 / cfg.noise.stated_factor_max, cfg.noise.stated_factor_max,
                                                cfg.noise.range_sigma_adaptive)
        self._hints: list[float] = []
        # The last range (gated or not): its innovation, variance, NIS and whether it was used.
        self.y: float | None = None
        self.S: float | None = None
        self.nis: float | None = None
        self.accepted: bool | None = None
        self._t: float | None = None  # last processed event time
        known = self.known_anchors(context)
        self._context = context
        self.hold, self._check = self._start_holds(known, stated=context.start_pose is not None)
        for aid, (x, y, sigma) in known.items():
            self.anchors.add_known(aid, x, y, sigma)

    # ------------------------------------------------------------------ the state, filterpy style
    @property
    def x(self) -> np.ndarray:
        return self.kf.x

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    @property
    def anchor_index(self) -> dict[str, int]:
        return self.anchors.index

    @property
    def cal_index(self) -> dict[str, int]:
        return self.calibration.index

    # the robot's own parts, by their names before they were the robot's
    prediction = property(lambda self: self.robot.prediction)
    odom_scale = property(lambda self: self.robot.odom_scale)
    median = property(lambda self: self.robot.median)
    consistency = property(lambda self: self.robot.consistency)
    _track = property(lambda self: self.robot.track)

    def _start_holds(self, known: dict, stated: bool) -> tuple[StartHold | None, StartHold | None]:
        """(the hold that waits for a start from 3+ known anchors when none is stated, the check
        of a stated start among them run beside the filter), either None."""
        if len(known) < MIN_KNOWN_FOR_START:
            return None, None
        cfg, xy = self.cfg, {a: v[:2] for a, v in known.items()}
        if not stated:
            return StartHold(xy, cfg.start, cfg.noise.range_sigma), None
        # A check beside the running filter: a fix ten times a second is enough to see the
        # fixes move (or jump: a first fix on a mirror image), none is waited for.
        return None, StartHold(xy, cfg.start, cfg.noise.range_sigma, fit_every_s=CHECK_FIT_EVERY_S)

    def known_anchors(self, context: EstimatorContext) -> dict[str, tuple[float, float, float]]:
        """id -> (x, y, sigma): the source's known anchors, then the configured ones."""
        cfg = self.cfg
        known = {str(a.id): (a.x, a.y, a.sigma) for a in context.known_anchors}
        for aid, v in cfg.anchors.known.items():
            if str(aid) not in known and len(v) >= 2:
                known[str(aid)] = (v[0], v[1], v[2] if len(v) > 2 else cfg.anchors.known_sigma)
        return known

    # ------------------------------------------------------------------ protocol
    def process(self, event: Event) -> None:
        with self._lock:
            if not self._stale(event):
                self._route(event)

    def _stale(self, event: Event) -> bool:
        """An event without a usable time, or older than the last (dropped); else its time is now."""
        t = getattr(event, "t", None)
        if t is None or not math.isfinite(t):
            self.stats.events_dropped += 1
            return True
        if self._t is not None and t < self._t:
            self.stats.events_dropped += 1  # older than the last update (seed failure 5)
            return True
        self._t = t
        return False

    def _route(self, event: Event) -> None:
        if self.hold is not None:
            start = self.hold.add(event)
            if start is not None:
                self._start(start)
            return
        self._dispatch(event, self.robot)
        if self._check is not None:
            found = self._check.add(event)
            if found is not None:
                self._check = None
                self._judge_start(found)

    def _judge_start(self, found: Start) -> None:
        """The stated start against the anchors' own: contradicted, the filter restarts from the
        anchors' start (the held events replayed)."""
        pose = self.robot.track.pose_at(found.t)
        if pose is None:
            return
        m, contradicted = judge_start(found, pose, self.cfg.start)
        self.stats.extra["start_check"] = check_record(found, m)
        if not contradicted:
            return
        stated, stats, t_now = self._context.start_pose, self.stats, self._t
        # A fresh filter, as if no start pose had been given: the track recorded so far was
        # dead-reckoned from the refuted pose, so it goes too (a hold records nothing before
        # its first fix either).
        self.__init__(self.cfg, replace(self._context, start_pose=None))
        self.stats.__dict__.update(stats.__dict__)  # the new parts hold the new object: keep its identity
        self.stats.extra["start_pose_contradicted"] = contradiction_record(stated, found, m)
        self._start(found)
        self._t = t_now

    def estimate(self) -> Estimate | None:
        with self._lock:
            if self._t is None or self.hold is not None:
                return None  # no start yet (holding for a fix from ranges)
            x, P = self.kf.x, self.kf.P
            return Estimate(t=self._t, pose=x[:3].copy(), cov=P[:3, :3].copy(),
                            anchors=AnchorSnapshot(self.anchors.index, x, P),  # type: ignore[arg-type]  # a read-only Mapping
                            calibration=self.calibration.estimate(), pending=dict(self.anchors.pending))

    def finish(self) -> None:
        with self._lock:
            self.stats.extra["range_sigma_m"] = float(self.range_sigma.sigma)
            if self.robot.odom_scale.samples:
                self.stats.extra["odometry_noise_factor"] = float(self.robot.odom_scale.factor)
            if self.stated_factor.samples or self._hints:
                self.stats.extra["stated_sigma_factor"] = float(self.stated_factor.sigma)
            self.stats.extra["anchors_in_state"] = len(self.anchors.index)
            self.stats.extra["pending"] = dict(self.anchors.pending)
            self.stats.extra["range_consistency"] = self.robot.consistency.report()

    def final_trajectory(self) -> Trajectory:
        return self.robot.track.trajectory()

    # ------------------------------------------------------------------ events
    def _dispatch(self, event: Event, r: RobotPart) -> None:
        """One event of robot ``r``'s; whatever it does to the state, never a NaN."""
        if r.prediction.t_pose is None:
            r.prediction.t_pose = event.t
        x_before = self.kf.x.copy()
        try:
            if isinstance(event, OdometryEvent):
                self._on_odometry(event, r)
            elif isinstance(event, RangeEvent):
                self._on_range(event, r)
            else:
                self._on_other(event, r)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError, ZeroDivisionError):
            self.stats.solver_recoveries += 1
        if not np.isfinite(self.kf.x).all():
            self.kf.x = x_before  # never emit NaN: forget the event's effect on the state
            self.stats.solver_recoveries += 1

    def _on_other(self, event: Event, r: RobotPart) -> None:
        self.stats.events_dropped += 1  # one robot's filter has no use for another robot's range

    def _start(self, start: Start) -> None:
        self.stats.extra["start_from_ranges"] = start_record(start)
        self.hold = None
        self._start_robot(start, self.robot)

    def _start_robot(self, start: Start, r: RobotPart) -> None:
        """Robot ``r`` at the start the hold found, its held events replayed from there."""
        kf, a = self.kf, r.at
        kf.x[a:a + 2] = start.xy
        kf.x[a + 2] = start.heading
        kf.decorrelate(a, 3)
        kf.P[a:a + 2, a:a + 2] = start.cov
        kf.P[a + 2, a + 2] = start.sigma_heading ** 2
        r.heading_odom = start.heading
        r.prediction.t_pose = start.t
        for ev in start.held:
            self._dispatch(ev, r)

    def _on_odometry(self, ev: OdometryEvent, r: RobotPart) -> None:
        if not all(map(math.isfinite, (ev.dx, ev.dy, ev.dtheta))):
            self.stats.events_dropped += 1
            return
        cov = ev.cov_matrix()
        if cov is not None and not (cov.shape == (3, 3) and np.all(np.isfinite(cov)) and np.all(np.diag(cov) >= 0.0)):
            cov = None  # a stated covariance that is not one: the noise model instead
        r.prediction.odometry(ev, cov)
        self.calibration.odometry_seen()
        r.heading_odom += ev.dtheta
        a = r.at
        if self.cfg.gauge.heading_sigma > 0.0:
            # weak heading observation from the integrated odometry heading (seed failure 3)
            if self.kf.update(np.array([a + 2]), np.array([1.0]), _wrap(r.heading_odom - self.kf.x[a + 2]),
                              self.cfg.gauge.heading_sigma ** 2):
                self._odometry_learnt(r, np.array([0.0, 0.0, 1.0]))
                self._after_update(r)
        r.track.append(ev.t, self.kf.x[a:a + 3])

    def _on_range(self, ev: RangeEvent, r: RobotPart) -> None:
        if not (math.isfinite(ev.range) and ev.range >= 0.0):
            self.stats.ranges_rejected += 1
            return
        r.prediction.to_time(ev.t)
        aid = str(ev.anchor)
        z = r.median(aid, ev.t, ev.range)
        sigma = ev.sigma if ev.sigma is not None and math.isfinite(ev.sigma) and ev.sigma > 0.0 else None
        if aid not in self.anchors.index:
            if self.cfg.anchors.init == "survey":
                _, s, b = self.calibration.lookup(aid)
                self.anchors.survey(aid, z, s, b, sigma, at=r.at, robot=r.robot)
                return
            self.anchors.add_unknown(aid, z, at=r.at)
        self._update_range(r, aid, z, sigma)
        if not r.prediction.has_odometry:
            r.track.append(ev.t, self.kf.x[r.at:r.at + 3])  # ranges alone: the pose after each update

    def _update_range(self, r: RobotPart, aid: str, z: float, sigma: float | None) -> None:
        kf, a = self.kf, r.at
        ia = self.anchors.index[aid]
        ic, s, b = self.calibration.lookup(aid)
        h, d_rob, d_anc, d_cal = range_model(kf.x[a:a + 2], kf.x[ia:ia + 2], s, b, self.cfg.numerics.distance_floor)
        if ic is None:
            idx, H = np.array([a, a + 1, ia, ia + 1]), np.concatenate([d_rob, d_anc])
        else:
            idx, H = np.array([a, a + 1, ia, ia + 1, ic, ic + 1]), np.concatenate([d_rob, d_anc, d_cal])
        R = (sigma * self.stated_factor.sigma if sigma else self.range_sigma.sigma) ** 2
        y = z - h
        S = kf.innovation_variance(idx, H, R)
        self.y, self.S, self.nis = y, S, y * y / S
        pred = r.prediction
        if pred.has_odometry and S > 0.0:
            r.odom_scale.add(y * y / S, pred.odom_factor * float(d_rob @ pred.D[:2, :2] @ d_rob) / S)
            pred.odom_factor = r.odom_scale.factor
        if sigma:
            self.stated_factor.add(y / sigma, (S - R) / (sigma * sigma))
        else:
            self.range_sigma.add(y, S - R)
        r.consistency.add(aid, y, self.nis, act=sigma is not None or self.cfg.consistency.suspend_adaptive)
        if r.consistency.suspended(aid):
            self.accepted = False  # its ranges disagree with the state: lean on odometry
            self.stats.ranges_rejected += 1
            return
        gate = self.cfg.gate.nis_max
        if gate > 0.0 and self.nis > gate:
            self.accepted = False
            self.stats.ranges_rejected += 1
            self.anchors.rejected(aid, y, S, pred.t_pose)
            return
        self.anchors.accepted(aid)
        self.accepted = kf.update(idx, H, y, R)
        if self.accepted:
            self.stats.ranges_used += 1
            self._odometry_learnt(r, np.array([d_rob[0], d_rob[1], 0.0]))
            self._after_update(r)

    def _odometry_learnt(self, r: RobotPart, h_pose: np.ndarray) -> None:
        """The update's (I - K H) on the pose's sensitivity to robot ``r``'s odometry factor."""
        a = r.at
        A = np.eye(3) - np.outer(self.kf.K[a:a + 3], h_pose)
        D = r.prediction.D
        r.prediction.D = A @ D @ A.T

    def _survey_sigma(self, stated: float | None) -> float:
        """The survey's unit: a statement times the data's factor on statements, else the
        survey's prior (survey.range_sigma). Not R's online estimate: on the regression sims it
        moved later anchors' tests (80 m loop: anchors 0.040 -> 0.087 m)."""
        return stated * self.stated_factor.sigma if stated else self.cfg.survey.range_sigma

    def _statement_hint(self, factor: float) -> None:
        """A survey fit's spread over the ranges' stated sigma: the factor until the
        innovations give one (their estimate replaces it after 30)."""
        sf = self.stated_factor
        if not sf.enabled or sf.estimated or not (math.isfinite(factor) and factor > 0.0):
            return
        self._hints.append(factor)
        sf.sigma = min(max(float(np.median(self._hints)), sf.lo), sf.hi)

    def _removed(self, i: int, k: int) -> None:
        self.calibration.removed(i, k)
        self.robot.consistency.retain(self.anchors.index)  # a re-surveyed anchor starts consistent

    # ------------------------------------------------------------------ numerical safety
    def _after_update(self, *robots: RobotPart) -> None:
        for r in robots:
            self.kf.x[r.at + 2] = _wrap(self.kf.x[r.at + 2])
        every = self.cfg.numerics.psd_check_every
        if every > 0 and self.kf.updates % every == 0:
            self._check_definite()

    def _check_definite(self) -> None:
        """Smallest eigenvalue of the free part of P; when it is not positive, reset the
        anchor block that carries the offending direction (seed failure 2), never NaN."""
        if self.kf.is_definite(self.cfg.numerics.min_eigenvalue):
            return
        for _ in range(3):
            w, direction, _, tol = self.kf.smallest_eigen()
            if w >= self.cfg.numerics.min_eigenvalue - tol:
                return
            worst = self.anchors.carrying(direction)
            if worst is None:
                break
            self.anchors.reset(worst)
            self.stats.extra["psd_resets"] += 1
        if self.kf.clip_spectrum():  # the offending direction is not an anchor's
            self.stats.solver_recoveries += 1
