"""The reference range-only EKF SLAM: every point of the seed's design, numpy only.

State ``x = [x, y, theta, v, w, (scale, offset), x_a1, y_a1, ...]``: the robot, the range
calibration (global by default, or one pair per anchor next to it) and every anchor that has
joined. Odometry events drive the prediction (their distance and heading change are the
control; v, w are then set from them); without odometry v and w are a random walk and the
seed's constant-velocity prediction runs to each range's time. Each range is one scalar
update, gated on its normalised innovation. Public ``x``, ``P`` and the last update's
innovation ``y``, its variance ``S`` and ``nis`` make consistency checks one line.

It never touches files or ground truth; ``rosam.runner`` feeds it events.
"""
from __future__ import annotations

import math
import threading
from collections import Counter, deque

import numpy as np

from rosam.core.estimator import AnchorEstimate, Estimate, EstimatorStats, RangeCalibration
from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext
from rosam.core.trilateration import StartFinder
from rosam.core.trajectory import Trajectory, TrajectoryRecorder

from .config import EKFConfig
from .models import constant_velocity_motion, odometry_motion, range_model
from .multilateration import fit_anchor

ROBOT = 5  # x, y, theta, v, w
GLOBAL = "*"  # key of the global range calibration
CALIBRATION_MODES = ("global", "per_anchor", "off")
INIT_MODES = ("survey", "unknown")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class EKF:
    name = "ekf"

    def __init__(self, config: EKFConfig | None = None, context: EstimatorContext | None = None):
        self.cfg = cfg = config or EKFConfig()
        context = context or EstimatorContext()
        self.cal_mode = cfg.range_calibration if cfg.range_calibration in CALIBRATION_MODES else "global"
        self.init_mode = cfg.anchor_init if cfg.anchor_init in INIT_MODES else "survey"
        self.stats = EstimatorStats()
        self.stats.extra.update(anchor_resets=0, anchors_surveyed=0, gate_resets=0, psd_resets=0)
        self._lock = threading.Lock()
        start = context.start_pose or (0.0, 0.0, 0.0)
        self.x = np.array([start[0], start[1], start[2], 0.0, 0.0], dtype=float)
        self.P = np.diag([cfg.start_sigma_xy ** 2, cfg.start_sigma_xy ** 2, cfg.start_sigma_theta ** 2,
                          cfg.start_sigma_v ** 2, cfg.start_sigma_w ** 2])
        self.anchor_index: dict[str, int] = {}
        self.cal_index: dict[str, int] = {}
        self._anchor_P0: dict[str, np.ndarray] = {}
        self._locked = np.zeros(ROBOT, dtype=bool)
        # Last update (filterpy style): innovation, its variance, NIS, and whether it was used.
        self.y: float | None = None
        self.S: float | None = None
        self.nis: float | None = None
        self.accepted: bool | None = None
        self._t: float | None = None  # last processed event time
        self._t_pose: float | None = None  # time the pose in x refers to
        self._t_odom: float | None = None  # end of the last odometry interval
        self._has_odometry = False
        self._odom_intervals: deque = deque(maxlen=5)  # the last odometry intervals (s)
        self._extrapolated = np.zeros(2)  # distance, turn extrapolated since the last odometry
        self._scale_held: list[int] = []  # scale entries held at 1 until odometry arrives
        self._heading_odom = float(start[2])
        self._rejections: Counter[str] = Counter()
        self._median: dict[str, deque] = {}
        self._survey: dict[str, deque] = {}
        self._survey_new: Counter[str] = Counter()
        self._surveyed: set[str] = set()  # anchors that joined by the survey (may be re-surveyed)
        self._reset_times: dict[str, deque] = {}
        self._rejected: dict[str, deque] = {}  # the current run of rejected innovations
        self._innovations: deque = deque(maxlen=max(cfg.range_sigma_window, 10))
        self._range_sigma = cfg.range_sigma
        self._updates = 0
        self._track = TrajectoryRecorder()
        # Start from ranges (live use: no start pose, known anchors): see _hold().
        self._finder: StartFinder | None = None
        self._first_fix = None  # (t, StartFix)
        self._held: list[Event] = []
        self._dr = np.zeros(ROBOT)  # dead reckoning since the first fix, heading 0 there
        self._dr_t: float | None = None
        self._dr_moved = False
        known_xy = {str(a.id): (a.x, a.y) for a in context.known_anchors}
        known_xy.update({str(k): (v[0], v[1]) for k, v in cfg.anchors.items() if len(v) >= 2})
        if context.start_pose is None and len(known_xy) >= 3:
            self._finder = StartFinder(known_xy, window_s=cfg.start_window_s, range_sigma=cfg.range_sigma)
        if self.cal_mode == "global":
            self._add_calibration(GLOBAL)
        for a in context.known_anchors:
            self._add_known(a.id, a.x, a.y, a.sigma)
        for aid, v in cfg.anchors.items():
            if str(aid) not in self.anchor_index and len(v) >= 2:
                self._add_known(str(aid), v[0], v[1], v[2] if len(v) > 2 else cfg.known_anchor_sigma)

    # ------------------------------------------------------------------ state layout
    def _grow(self, values, cov_diag) -> int:
        """Append entries to the state (no cross terms); returns the first new index."""
        i = len(self.x)
        k = len(values)
        self.x = np.concatenate([self.x, np.asarray(values, dtype=float)])
        P = np.zeros((i + k, i + k))
        P[:i, :i] = self.P
        P[i:, i:] = np.diag(cov_diag)
        self.P = P
        self._locked = np.concatenate([self._locked, np.zeros(k, dtype=bool)])
        return i

    def _add_calibration(self, key: str) -> None:
        i = self._grow([1.0, 0.0], [self.cfg.scale_sigma0 ** 2, self.cfg.offset_sigma0 ** 2])
        self.cal_index[key] = i
        if self.cfg.scale_needs_odometry and not self._has_odometry:
            # Ranges alone cannot tell a range scale from the map's size (z = s d is unchanged
            # when the map grows by k and s shrinks by k); the EKF's linearisation then drifts
            # along that direction faster than anchor priors hold it (readme). Hold s at 1
            # until odometry gives the metric.
            self._locked[i] = True
            self.P[i, i] = 0.0
            self._scale_held.append(i)

    def _add_anchor(self, aid: str, xy, cov: np.ndarray, cross_with_robot: bool = False,
                    d_calibration: np.ndarray | None = None) -> None:
        if self.cal_mode == "per_anchor" and aid not in self.cal_index:
            self._add_calibration(aid)
        i = self._grow(xy, [0.0, 0.0])
        self.P[i:i + 2, i:i + 2] = cov
        if cross_with_robot:
            # Surveyed in the robot's frame: the anchor = robot position + fitted offset, so
            # it inherits the robot position's uncertainty and its correlations.
            # The fit also assumed the current range calibration: anchor = robot + offset(s, b),
            # so J = [I | d xy / d(s, b)] over (robot xy, calibration).
            rows = [0, 1]
            J = np.eye(2)
            ic = self.cal_index.get(aid, self.cal_index.get(GLOBAL))
            if self.cfg.survey_calibration_cross and d_calibration is not None and ic is not None:
                rows += [ic, ic + 1]
                J = np.hstack([J, d_calibration])
            cross = J @ self.P[rows, :i]
            self.P[i:i + 2, :i] = cross
            self.P[:i, i:i + 2] = cross.T
            self.P[i:i + 2, i:i + 2] += J @ self.P[np.ix_(rows, rows)] @ J.T
        self.anchor_index[aid] = i
        self._anchor_P0[aid] = self.P[i:i + 2, i:i + 2].copy()
        if aid == self.cfg.reference_anchor:
            self._lock_block(i)

    def _add_known(self, aid: str, x: float, y: float, sigma: float) -> None:
        self._add_anchor(str(aid), [x, y], np.eye(2) * float(sigma) ** 2)
        if sigma <= 0.0:
            self._lock_block(self.anchor_index[str(aid)])

    def _lock_block(self, i: int) -> None:
        """Gauge anchor (seed failure 1): covariance 0, so no update ever moves it."""
        self._locked[i:i + 2] = True
        self.P[i:i + 2, :] = 0.0
        self.P[:, i:i + 2] = 0.0

    def _reset_anchor(self, aid: str) -> None:
        """Back to the initial covariance with no cross terms: the filter had grown too sure."""
        i = self.anchor_index[aid]
        self.P[i:i + 2, :] = 0.0
        self.P[:, i:i + 2] = 0.0
        if not self._locked[i]:
            self.P[i:i + 2, i:i + 2] = self._anchor_P0[aid]
        self.stats.extra["anchor_resets"] += 1

    # ------------------------------------------------------------------ protocol
    def process(self, event: Event) -> None:
        with self._lock:
            t = getattr(event, "t", None)
            if t is None or not math.isfinite(t):
                self.stats.events_dropped += 1
                return
            if self._t is not None and t < self._t:
                self.stats.events_dropped += 1  # older than the last update (seed failure 5)
                return
            if self._finder is not None:
                self._hold(event)
                self._t = t
                return
            self._dispatch(event)
            self._t = t

    def _dispatch(self, event: Event) -> None:
        t = event.t
        if self._t_pose is None:
            self._t_pose = t
        backup = (self.x.copy(), self.P.copy())
        try:
            if isinstance(event, OdometryEvent):
                self._on_odometry(event)
            elif isinstance(event, RangeEvent):
                self._on_range(event)
            else:
                self.stats.events_dropped += 1
                return
        except (np.linalg.LinAlgError, FloatingPointError, ValueError, ZeroDivisionError):
            self.x, self.P = backup
            self.stats.solver_recoveries += 1
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.P))):
            self.x, self.P = backup  # never emit NaN: forget the event instead
            self.stats.solver_recoveries += 1

    def _hold(self, event: Event) -> None:
        """Before the start is known: fix the position from ranges to known anchors, then the
        heading from the direction the fixes move in against the odometry's own direction of
        travel (ranges carry no heading; a filter started 90 degrees off in heading does not
        come back by linearised updates). Then start at the first fix and replay from there."""
        if isinstance(event, OdometryEvent) and self._first_fix is not None:
            if not (math.isfinite(event.distance) and math.isfinite(event.dheading)):
                return
            self._held.append(event)
            self._dr, _ = odometry_motion(self._dr, event.distance, event.dheading)
            self._dr_moved = True
            return
        if not isinstance(event, RangeEvent):
            return
        fix = self._finder.add(event)
        if self._first_fix is None:
            if fix is not None:
                self._first_fix = (event.t, fix)
            return
        self._held.append(event)
        t0, fix0 = self._first_fix
        heading = None
        if fix is not None:
            disp = fix.xy - fix0.xy
            if math.hypot(*disp) >= self.cfg.start_heading_baseline:
                local = math.atan2(self._dr[1], self._dr[0]) if self._dr_moved else 0.0
                heading = math.atan2(disp[1], disp[0]) - local
                # the direction of a chord of length L from two fixes of sigma s: ~ sqrt(2) s / L
                s = math.sqrt(max(np.trace(fix.cov) + np.trace(fix0.cov), 0.0) / 2.0)
                sigma_h = max(2.0 * s / math.hypot(*disp), 0.05)
        if heading is None and event.t - t0 <= self.cfg.start_hold_max_s:
            return
        if heading is None:  # never moved: position known, heading not
            heading, sigma_h = 0.0, math.pi
        self._start(t0, fix0, _wrap(heading), sigma_h)

    def _start(self, t0: float, fix, heading: float, sigma_h: float) -> None:
        self.x[0:2] = fix.xy
        self.x[2] = heading
        self.P[0:2, :] = 0.0
        self.P[:, 0:2] = 0.0
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[0:2, 0:2] = fix.cov
        self.P[2, 2] = sigma_h ** 2
        self._heading_odom = heading
        self._t_pose = t0
        self.stats.extra["start_from_ranges"] = dict(t=t0, xy=[float(v) for v in fix.xy], heading=heading,
                                                     sigma_heading=sigma_h, anchors=fix.n_anchors)
        held, self._held, self._finder = self._held, [], None
        for ev in held:
            self._dispatch(ev)

    def estimate(self) -> Estimate | None:
        with self._lock:
            if self._t is None or self._finder is not None:
                return None  # no start yet (holding for a fix from ranges)
            anchors = {a: AnchorEstimate(self.x[i:i + 2].copy(), self.P[i:i + 2, i:i + 2].copy())
                       for a, i in self.anchor_index.items()}
            return Estimate(t=self._t, pose=self.x[:3].copy(), cov=self.P[:3, :3].copy(),
                            anchors=anchors, calibration=self._calibration())

    def finish(self) -> None:
        with self._lock:
            self.stats.extra["range_sigma_m"] = float(self._range_sigma)
            self.stats.extra["anchors_in_state"] = len(self.anchor_index)

    def final_trajectory(self) -> Trajectory:
        return self._track.trajectory()

    def _calibration(self) -> RangeCalibration:
        cal = RangeCalibration()
        if GLOBAL in self.cal_index:
            i = self.cal_index[GLOBAL]
            cal.scale, cal.offset = float(self.x[i]), float(self.x[i + 1])
        for a, i in self.cal_index.items():
            if a != GLOBAL:
                cal.per_anchor[a] = (float(self.x[i]), float(self.x[i + 1]))
        return cal

    # ------------------------------------------------------------------ prediction
    def _propagate(self, F: np.ndarray, dt: float, random_walk_vw: bool, motion=None) -> None:
        """P <- F P F^T + Q for F = blockdiag(F_robot, I), in O(n^2). ``motion`` = (d, dh,
        heading at mid-interval) adds the odometry noise of that increment."""
        self.P[:ROBOT, :] = F @ self.P[:ROBOT, :]
        self.P[:, :ROBOT] = self.P[:, :ROBOT] @ F.T
        cfg = self.cfg
        k = max(dt, 0.0) * cfg.predict_rate_hz  # prediction steps this interval stands for
        q = np.full(len(self.x), cfg.q_other * k)
        q[0] = q[1] = cfg.q_xy ** 2 * k
        q[2] = cfg.q_theta ** 2 * k
        if random_walk_vw:
            q[3], q[4] = cfg.q_v ** 2 * k, cfg.q_w ** 2 * k
        for i in self.cal_index.values():
            q[i] = q[i + 1] = cfg.q_calibration * k
        q[self._locked] = 0.0
        self.P[np.diag_indices_from(self.P)] += q
        if motion is not None:
            self.P[:3, :3] += self._odometry_noise(*motion)

    def _odometry_noise(self, d: float, dh: float, mid: float) -> np.ndarray:
        """Q of one odometry increment from the per-distance / per-turn noise model."""
        cfg = self.cfg
        c, s = math.cos(mid), math.sin(mid)
        ad, ah = abs(d), abs(dh)
        var_d = cfg.odom_sigma_d ** 2 * ad
        var_h = cfg.odom_sigma_h_per_m ** 2 * ad + cfg.odom_sigma_h_per_rad ** 2 * ah
        G = np.array([[c, -0.5 * d * s], [s, 0.5 * d * c], [0.0, 1.0]])
        Q = (G * np.array([var_d, var_h])) @ G.T
        n = np.array([-s, c])
        Q[:2, :2] += cfg.odom_sigma_lateral ** 2 * ad * np.outer(n, n)
        return Q

    def _predict_cv(self, t: float) -> None:
        if self._has_odometry and self._odom_intervals:
            # Extrapolate at most one usual odometry interval past the last increment: when
            # odometry stalls, the robot is not driven on at its last speed.
            t = min(t, max(self._t_pose, self._t_odom + float(np.median(self._odom_intervals))))
        dt = t - self._t_pose
        if dt <= 0.0:
            return
        # Between odometry events the pose is extrapolated with the odometry's last v, w: that
        # motion carries the odometry noise model too.
        motion = (self.x[3] * dt, self.x[4] * dt, self.x[2] + 0.5 * self.x[4] * dt) if self._has_odometry else None
        if self._has_odometry:
            self._extrapolated += (self.x[3] * dt, self.x[4] * dt)
        self.x[:ROBOT], F = constant_velocity_motion(self.x[:ROBOT], dt)
        self.x[2] = _wrap(self.x[2])
        self._propagate(F, dt, random_walk_vw=not self._has_odometry, motion=motion)
        self._t_pose = t

    def _on_odometry(self, ev: OdometryEvent) -> None:
        interval = ev.t - self._t_odom if self._t_odom is not None else 0.0
        # Part of this increment may already have been extrapolated (to ranges' times) with
        # the previous velocity; apply what is left of it, in distance and turn, not in time:
        # then the poses add up to the odometry exactly however its stamps jitter (live
        # stamps are arrival times), and an over-extrapolation is taken back.
        dt = max(ev.t - self._t_pose, 0.0)
        d, dh = ev.distance - self._extrapolated[0], ev.dheading - self._extrapolated[1]
        self._extrapolated = np.zeros(2)
        motion = (d, dh, self.x[2] + 0.5 * dh)
        self.x[:ROBOT], F = odometry_motion(self.x[:ROBOT], d, dh)
        self.x[2] = _wrap(self.x[2])
        self._propagate(F, dt, random_walk_vw=False, motion=motion)
        # v and w are now the odometry's, not estimated: drop their correlations. The
        # interval is kept within [1/2, 2] x the median of the last ones: stamped on arrival
        # (live), one interval can be a few ms while the increment covers the usual one, and
        # v = d / that interval would throw the extrapolation to the next range far off.
        span = interval if interval > 0.0 else dt
        if interval > 0.0:
            self._odom_intervals.append(interval)
            typical = float(np.median(self._odom_intervals))
            span = min(max(interval, 0.5 * typical), 2.0 * typical)
        self.x[3] = ev.distance / span if span > 0.0 else 0.0
        self.x[4] = ev.dheading / span if span > 0.0 else 0.0
        self.P[3:5, :] = 0.0
        self.P[:, 3:5] = 0.0
        self.P[3, 3] = self.P[4, 4] = self.cfg.q_other
        if not self._has_odometry:
            for i in self._scale_held:  # a metric reference now: learn the scale from its prior
                self._locked[i] = False
                self.P[i, i] = self.cfg.scale_sigma0 ** 2
            self._scale_held = []
        self._has_odometry = True
        self._t_odom = self._t_pose = ev.t
        self._heading_odom += ev.dheading
        if self.cfg.heading_sigma > 0.0:
            self._update_heading()
        self._track.append(ev.t, self.x[:3])

    # ------------------------------------------------------------------ updates
    def _scalar_update(self, idx, h, y: float, R: float) -> bool:
        """Kalman update with a sparse measurement row (columns ``idx``, values ``h``).

        Joseph form P = (I-KH) P (I-KH)^T + K R K^T rather than (I-KH) P: it stays symmetric
        positive semi-definite under round-off and with a gain that is not exactly optimal
        (gated, floored or after a reset), where the short form loses definiteness (seed
        failure 2). Evaluated in O(n^2) using the sparsity of H.
        """
        PHt = self.P[:, idx] @ h
        S = float(h @ PHt[idx]) + R
        if not (S > 0.0 and math.isfinite(S)):
            return False
        K = PHt / S
        K[self._locked] = 0.0
        M = self.P - np.outer(K, PHt)  # (I - K H) P, since H P = (P H^T)^T
        MHt = M[:, idx] @ h
        self.P = M - np.outer(MHt, K) + R * np.outer(K, K)
        self.P = 0.5 * (self.P + self.P.T)  # symmetrise after every update
        self.x += K * y
        self.x[2] = _wrap(self.x[2])
        self._updates += 1
        if self.cfg.psd_check_every > 0 and self._updates % self.cfg.psd_check_every == 0:
            self._check_definite()
        return True

    def _update_heading(self) -> None:
        y = _wrap(self._heading_odom - self.x[2])
        self._scalar_update(np.array([2]), np.array([1.0]), y, self.cfg.heading_sigma ** 2)

    def _on_range(self, ev: RangeEvent) -> None:
        if not (math.isfinite(ev.range) and ev.range >= 0.0):
            self.stats.ranges_rejected += 1
            return
        self._predict_cv(ev.t)
        aid = str(ev.anchor)
        z = self._prefilter(aid, ev.t, ev.range)
        if aid not in self.anchor_index:
            if self.init_mode == "survey":
                self._survey_range(aid, z)
                return
            self._add_anchor(aid, self._guess(aid, z), np.eye(2) * self.cfg.anchor_unknown_cov)
        self._update_range(aid, z, ev.sigma)
        if not self._has_odometry:
            # Ranges alone: the trajectory is the pose after each range update.
            self._track.append(ev.t, self.x[:3])

    def _prefilter(self, aid: str, t: float, z: float) -> float:
        """Median of the anchor's last ranges (seed failure 4); window 1 = off."""
        n = self.cfg.median_window
        if n <= 1:
            return z
        buf = self._median.setdefault(aid, deque(maxlen=n))
        buf.append((t, z))
        recent = [r for s, r in buf if t - s <= self.cfg.median_max_age_s]
        return float(np.median(recent))

    def _cal(self, aid: str):
        i = self.cal_index.get(aid, self.cal_index.get(GLOBAL))
        if i is None:
            return None, 1.0, 0.0
        return i, float(self.x[i]), float(self.x[i + 1])

    def _update_range(self, aid: str, z: float, sigma: float | None) -> None:
        ia = self.anchor_index[aid]
        ic, s, b = self._cal(aid)
        h, d_rob, d_anc, d_cal = range_model(self.x[0:2], self.x[ia:ia + 2], s, b, self.cfg.distance_floor)
        if ic is None:
            idx, H = np.array([0, 1, ia, ia + 1]), np.concatenate([d_rob, d_anc])
        else:
            idx, H = np.array([0, 1, ia, ia + 1, ic, ic + 1]), np.concatenate([d_rob, d_anc, d_cal])
        R = (sigma if sigma else self._range_sigma) ** 2
        y = z - h
        HPHt = float(H @ (self.P[np.ix_(idx, idx)] @ H))
        S = HPHt + R
        self.y, self.S, self.nis = y, S, y * y / S
        self._adapt_range_sigma(y, HPHt)
        if self.cfg.gate > 0.0 and self.nis > self.cfg.gate:
            self.accepted = False
            self.stats.ranges_rejected += 1
            self._rejections[aid] += 1
            run = self._rejected.setdefault(aid, deque(maxlen=max(self.cfg.gate_resets_after, 1)))
            run.append(y)
            if self._rejections[aid] >= self.cfg.gate_resets_after > 0:
                self._reset_anchor(aid)  # seed: 3 rejections in a row -> the filter is over-sure
                self.stats.extra["gate_resets"] += 1
                self._rejections[aid] = 0
                if self._consistent(run, S):
                    self._maybe_resurvey(aid)
            return
        self._rejections[aid] = 0
        self._rejected.pop(aid, None)
        self.accepted = self._scalar_update(idx, H, y, R)
        if self.accepted:
            self.stats.ranges_used += 1

    def _adapt_range_sigma(self, y: float, HPHt: float) -> None:
        """R from the data: var(y) = H P H^T + R, with var(y) from the MAD (robust to the
        outliers the gate is there for)."""
        if not self.cfg.range_sigma_adaptive:
            return
        self._innovations.append((abs(y), HPHt))
        if len(self._innovations) < 30:
            return
        a = np.asarray(self._innovations)
        var = (1.4826 * np.median(a[:, 0])) ** 2 - np.median(a[:, 1])
        sig = math.sqrt(max(var, 0.0))
        self._range_sigma = min(max(sig, self.cfg.range_sigma_min), self.cfg.range_sigma_max)

    # ------------------------------------------------------------------ anchors
    def _guess(self, aid: str, z: float):
        g = self.cfg.anchor_guesses.get(aid)
        if g is not None and len(g) >= 2:
            return [float(g[0]), float(g[1])]
        th = self.x[2] + 0.5 * math.pi
        return [self.x[0] + z * math.cos(th), self.x[1] + z * math.sin(th)]

    def _survey_range(self, aid: str, z: float) -> None:
        """Delayed initialisation: collect (dead-reckoned position, range) until the
        multilateration is well conditioned and unambiguous, then add the anchor."""
        buf = self._survey.setdefault(aid, deque(maxlen=self.cfg.survey_max_ranges))
        buf.append((self.x[0], self.x[1], z))
        self._survey_new[aid] += 1
        if len(buf) < self.cfg.survey_min_ranges or self._survey_new[aid] < self.cfg.survey_every:
            return
        self._survey_new[aid] = 0
        data = np.asarray(buf)
        if np.ptp(data[:, :2], axis=0).max() < self.cfg.survey_min_baseline:
            return  # the robot has not moved (or runs without odometry): nothing to fit
        if self.cfg.survey_needs_bend:
            # The mirror image across a straight path is told apart only by how the path
            # bends; a bend smaller than the robot's own position uncertainty may be drift,
            # so the fit's cost gap (which takes the positions as exact) does not count yet.
            bend = np.linalg.svd(data[:, :2] - data[:, :2].mean(0), compute_uv=False)[-1] / math.sqrt(len(data))
            if bend < self.cfg.survey_bend_sigmas * math.sqrt(max(float(np.max(np.linalg.eigvalsh(self.P[0:2, 0:2]))), 0.0)):
                return
        ic, s, b = self._cal(aid)
        fit = fit_anchor(data[:, :2], data[:, 2], s, b, sigma_floor=self.cfg.range_sigma_min,
                         grid=self.cfg.survey_grid)
        if fit is None or fit.runner_up_gap < self.cfg.survey_ambiguity:
            return
        if math.sqrt(float(np.max(np.linalg.eigvalsh(fit.cov)))) > self.cfg.survey_max_sigma:
            return
        self._add_anchor(aid, fit.xy, fit.cov * self.cfg.survey_cov_inflation, cross_with_robot=True,
                         d_calibration=fit.d_calibration)
        self.stats.extra["anchors_surveyed"] += 1
        self._surveyed.add(aid)
        del self._survey[aid]

    def _maybe_resurvey(self, aid: str) -> None:
        """A reset that does not help means the anchor sits in the wrong basin (a mirror
        image surveyed from a path that looked straight, a fit dragged by outliers): the
        seed's reset keeps it there, since its initial covariance is the fit's. When a
        surveyed anchor needs `resurvey_after_resets` gate resets within `resurvey_window_s`,
        each after rejections that agree (one state error, not independent NLOS outliers),
        it leaves the state and is surveyed again from new ranges (delayed initialisation
        once more), now along the path that has since bent."""
        n = self.cfg.resurvey_after_resets
        if n <= 0 or aid not in self._surveyed or self._t is None:
            return
        times = self._reset_times.setdefault(aid, deque(maxlen=n))
        times.append(self._t_pose if self._t_pose is not None else 0.0)
        if len(times) < n or times[-1] - times[0] > self.cfg.resurvey_window_s:
            return
        self._remove_anchor(aid)
        self.stats.extra["anchors_resurveyed"] = self.stats.extra.get("anchors_resurveyed", 0) + 1

    def _consistent(self, run, S: float) -> bool:
        """Do the rejected innovations in a row tell of one state error rather than
        independent outliers? A wrong anchor gives innovations of one sign that agree with
        each other; NLOS ranges are independent, their spread as large as their size."""
        ys = np.asarray(run)
        if not (np.all(ys > 0.0) or np.all(ys < 0.0)):
            return False
        return float(np.ptp(ys)) <= max(0.25 * float(np.min(np.abs(ys))), math.sqrt(self.cfg.gate * S))

    def _remove_anchor(self, aid: str) -> None:
        i = self.anchor_index.pop(aid)
        keep = np.r_[0:i, i + 2:len(self.x)]
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        self._locked = self._locked[keep]
        shift = lambda j: j - 2 if j > i else j  # noqa: E731
        self.anchor_index = {a: shift(j) for a, j in self.anchor_index.items()}
        self.cal_index = {a: shift(j) for a, j in self.cal_index.items()}
        self._scale_held = [shift(j) for j in self._scale_held]
        self._anchor_P0.pop(aid, None)
        self._surveyed.discard(aid)
        self._reset_times.pop(aid, None)
        self._rejections.pop(aid, None)
        self._rejected.pop(aid, None)
        self._survey.pop(aid, None)
        self._survey_new.pop(aid, None)

    def _check_definite(self) -> None:
        """Smallest eigenvalue of the free part of P; when it is not positive, reset the
        anchor block that carries the offending direction (seed failure 2), never NaN."""
        free = np.flatnonzero(~self._locked)
        for _ in range(3):
            Pf = self.P[np.ix_(free, free)]
            w, V = np.linalg.eigh(Pf)
            tol = self.cfg.min_eigenvalue - 1e-10 * max(float(np.max(np.diag(Pf))), 1.0)
            if w[0] >= tol:
                return
            mass = V[:, 0] ** 2
            full = np.zeros(len(self.x))
            full[free] = mass
            worst = max(self.anchor_index, key=lambda a: full[self.anchor_index[a]:self.anchor_index[a] + 2].sum(),
                        default=None)
            if worst is None or full[self.anchor_index[worst]:self.anchor_index[worst] + 2].sum() < 0.1:
                break
            self._reset_anchor(worst)
            self.stats.extra["psd_resets"] += 1
        # The offending direction is not an anchor's: clip the spectrum instead.
        Pf = self.P[np.ix_(free, free)]
        w, V = np.linalg.eigh(Pf)
        if w[0] < 0.0:
            self.P[np.ix_(free, free)] = (V * np.maximum(w, 1e-12)) @ V.T
            self.stats.solver_recoveries += 1
