"""The robot's track: keyframes, the odometry composed since the latest one, ranges waiting
for the odometry that brackets them, and the two trajectories it gives (the online pose after
every event, the final trajectory of every odometry time).

Ranges are held until the next odometry event so the sensor position at the range's time is
interpolated along that step; a range then hangs on the latest keyframe with that offset (the
partial odometry), whose uncertainty is folded into the range sigma. Without odometry in the
stream keyframes are made at ranges, with a random-walk motion prior between them.
No gtsam here: the window reads and writes the keyframe poses as arrays.
"""
from __future__ import annotations

import math
from array import array

import numpy as np

from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.range_noise import MIN_SAMPLES, AdaptiveRangeSigma
from rosam.core.spill import SpillRows
from rosam.core.trajectory import Trajectory

from .config import OdometryConfig, WindowConfig
from .graph import BetweenRecord, RangeRecord
from .motion import Increment, MotionNoise, between_many, carried, compose, compose_many, full, interpolate_step, upper
from .rows import Rows

# Without odometry a keyframe closes at the first range range_only_keyframe_s after the last,
# less this slack: a device's rounds arrive every 0.1 s give or take a few ms, and a round
# 1 ms early waited a whole round for its keyframe (the live pose then trailed the tag).
KEYFRAME_SLACK = 0.9


def sensor_positions(P: np.ndarray, recs) -> np.ndarray:
    """(N, 2) sensor positions of range records on keyframe poses ``P`` (N_kf, 3)."""
    k = np.array([r.k for r in recs])
    off = np.array([r.offset for r in recs])
    th = P[k, 2]
    return np.column_stack([P[k, 0] + np.cos(th) * off[:, 0] - np.sin(th) * off[:, 1],
                            P[k, 1] + np.sin(th) * off[:, 0] + np.cos(th) * off[:, 1]])


class Track:
    def __init__(self, window: WindowConfig, odometry: OdometryConfig, range_noise,
                 start: np.ndarray, start_cov: np.ndarray, spill: bool = False):
        """``range_noise``: the sigma of ranges that state none, its ``.sigma`` read as each
        range is placed (estimated online: rosam.core.range_noise), or a constant (m).
        ``spill`` (a live source): the per-event rows of the final trajectory go to a
        temporary file as they come (rosam.core.spill), so memory does not grow with them."""
        if isinstance(range_noise, (int, float)):
            range_noise = AdaptiveRangeSigma(float(range_noise), MIN_SAMPLES, 0.0, math.inf, enabled=False)
            range_noise.stated_factor = 1.0  # a stated sigma as it is
        self.wcfg, self.ocfg, self.range_noise = window, odometry, range_noise
        self.motion = MotionNoise(odometry.sigma_xy_per_sqrt_m, odometry.sigma_theta_per_sqrt_m,
                                  odometry.sigma_theta_per_sqrt_rad, odometry.sigma_floor)
        self.start = start  # the gauge: the first pose and its prior covariance
        self.start_cov = start_cov
        self.kf_t = array("d")
        self.kf_pose = Rows(3)
        self.inc = Increment()
        # The latest keyframe's covariance: predicted by odometry at each keyframe, replaced by
        # the window's marginal every cov_every updates.
        self.kf_cov: np.ndarray | None = None
        self.t0: float | None = None
        self.t_odo: float | None = None
        self.range_only = False
        self.t_range: float | None = None  # the newest range's time (range-only tracking)
        self.pending: list[RangeEvent] = []
        self.distance = 0.0  # driven so far
        # (t, keyframe, relative pose x, y, theta) at every odometry event, for the final
        # trajectory: inputs, final when appended (only the keyframes move), so they can spill.
        self._ev = SpillRows(5, spill)
        self._step = Rows(3)  # keyframe i -> i+1 odometry
        self.on_first_keyframe = lambda t: None  # the smoother enters known anchors there

    def __len__(self) -> int:
        return len(self.kf_pose)

    # One robot: keyframe times rise with their numbers, and the newest keyframe is the only
    # robot's newest (robots.MultiTrack answers both otherwise for the window).
    interleaved = False

    def other_newest(self) -> list[int]:
        """Keyframes that are a robot's newest, besides the newest of all: none here."""
        return []

    # ------------------------------------------------------------------ intake
    def take(self, ev):
        """The records one event produces, in order: RangeRecords (a range placed on a
        keyframe) and BetweenRecords (a new keyframe and the odometry that led to it). A
        generator: the caller handles each record before the next is made (a range's gate
        sees the state before the keyframe that follows it)."""
        if self.t0 is None:
            self.t0 = ev.t
        if isinstance(ev, OdometryEvent):
            return self._odometry(ev)
        return self._range(ev)

    def _odometry(self, ev: OdometryEvent):
        if not self.kf_pose:
            self._first_keyframe(ev.t)
            self.t_odo = ev.t
            return
        t_prev = self.t_odo if self.t_odo is not None else self.kf_t[-1]
        dt = ev.t - t_prev
        step = (ev.dx, ev.dy, ev.dtheta)
        var = self.inc.var_xy()
        for r in self.pending:
            f = (r.t - t_prev) / dt if dt > 0 else 1.0
            yield self.place(r, compose(self.inc.xyt, interpolate_step(step, f)), var)
        self.pending.clear()
        cov = ev.cov_matrix() if ev.cov is not None else self.motion.step_cov(math.hypot(ev.dx, ev.dy), ev.dtheta)
        self.inc.add(step, cov)
        self.t_odo = ev.t
        x, y, th = self.inc.xyt
        self._ev.append((ev.t, len(self.kf_pose) - 1, x, y, th))
        if ev.t - self.kf_t[-1] >= self.wcfg.keyframe_s or self.inc.distance >= self.wcfg.keyframe_m:
            yield self.new_keyframe(ev.t)

    def _range(self, ev: RangeEvent):
        if self.t_odo is None and not self.range_only and ev.t - self.t0 >= self.ocfg.no_odometry_after_s:
            self.range_only = True  # no odometry in this stream: random-walk poses
            # The ranges held meanwhile get keyframes at their own times, as later ones do: hung
            # on one pose, the first seconds of a moving tag bent the map (known anchors 0.2 m off
            # for the rest of the run once the range sigma was the true 0.08 m, not 0.5 m).
            held, self.pending = self.pending, []
            for r in held:
                yield from self._range_only(r)
        if not self.range_only:
            self.pending.append(ev)
            yield from self.flush(force=False)
            return
        yield from self._range_only(ev)

    def _range_only(self, ev: RangeEvent):
        self.t_range = ev.t
        if not self.kf_pose:
            self._first_keyframe(ev.t)
        if len(self.kf_pose) > 1 and ev.t - self.kf_t[-1] < KEYFRAME_SLACK * self.ocfg.range_only_keyframe_s:
            if ev.t <= self.kf_t[-1] and not self.pending:
                # Stamped with the newest keyframe (a device reports a round of anchors in one
                # line, one arrival stamp): on it now, so the round's pose has the whole round.
                yield self.place(ev, (0.0, 0.0, 0.0), self.inc.var_xy())
            else:
                self.pending.append(ev)
            return
        self.pending.append(ev)
        # The interval's ranges close a keyframe at the newest one and hang on it (the window
        # solves it with them); each sits where the constant-velocity track puts it at its own
        # time. From the third keyframe on the motion prior is a constant velocity up to a
        # white-noise acceleration over three keyframes (factors.constant_velocity_factor): the
        # velocity is then the window's estimate, not the difference of two noisy keyframes.
        # The random walk (mean: that velocity's displacement) is the first step's prior and
        # the fallback when a rebuilt window cuts a triple.
        v = self.velocity()
        if ev.t > self.kf_t[-1]:
            dt = ev.t - self.kf_t[-1]
            q = self.ocfg.random_walk_sigma ** 2 * dt
            self.inc.pose = np.array([*self._to_body(v * dt, self.kf_pose[-1][2]), 0.0])
            self.inc.cov = np.diag([q, q, self.ocfg.random_walk_theta_sigma ** 2 * dt])
            rec = self.new_keyframe(ev.t)
            if rec.i >= 1:  # a velocity to keep: the constant-velocity factor (rel, cov its fallback)
                dt1 = self.kf_t[rec.i] - self.kf_t[rec.i - 1]
                sv = self.ocfg.accel_sigma * math.sqrt((dt1 + dt) / 3.0)
                rec.cv = (rec.i - 1, dt1, dt, sv, self.ocfg.random_walk_theta_sigma * math.sqrt(dt))
            yield rec
            self._ev.append((ev.t, len(self.kf_pose) - 1, 0.0, 0.0, 0.0))
        th = self.kf_pose[-1][2]
        for r in self.pending:
            back = self._to_body(-v * (self.kf_t[-1] - r.t), th)
            yield self.place(r, (back[0], back[1], 0.0), self.inc.var_xy())
        self.pending.clear()

    def velocity(self) -> np.ndarray:
        """World-frame velocity from the newest keyframe back over the span that balances the
        keyframes' position noise against the tag's acceleration (zero before two keyframes).

        Between the two newest keyframes (0.1 s apart) the velocity carried each range's pose
        and the online pose forward with the newest keyframe's whole position error twice over
        (0.05 m over 0.1 s: 0.7 m/s). Over a span T the noise is sqrt(2) sigma_p / T and the
        bias of a constant acceleration a is a T / 2: their sum is least at
        T = sqrt(2 sqrt(2) sigma_p / a), with sigma_p the newest keyframe's and a the motion
        prior's accel_sigma; at least one keyframe interval, at most half the window's lag."""
        if len(self.kf_pose) < 2 or self.kf_t[-1] <= self.kf_t[-2]:
            return np.zeros(2)
        span = 0.0
        if self.kf_cov is not None:
            sigma_p = math.sqrt(max(0.5 * (self.kf_cov[0, 0] + self.kf_cov[1, 1]), 0.0))
            span = min(math.sqrt(2.0 * math.sqrt(2.0) * sigma_p / self.ocfg.accel_sigma), 0.5 * self.wcfg.lag_s)
        j = len(self.kf_pose) - 2
        while j > 0 and self.kf_t[-1] - self.kf_t[j] < span:
            j -= 1
        a, b = self.kf_pose[j], self.kf_pose[-1]
        v = np.array([b[0] - a[0], b[1] - a[1]]) / (self.kf_t[-1] - self.kf_t[j])
        return v if np.all(np.isfinite(v)) else np.zeros(2)

    @staticmethod
    def _to_body(d, theta: float):
        c, s = math.cos(theta), math.sin(theta)
        return (c * d[0] + s * d[1], -s * d[0] + c * d[1])

    def flush(self, force: bool):
        """Ranges waiting for odometry that stopped coming hang on the last pose as is."""
        if not self.pending or not self.kf_pose:
            if force:
                self.pending.clear()
            return
        t_odo = self.t_odo if self.t_odo is not None else self.kf_t[-1]
        if force or self.pending[-1].t - t_odo > self.ocfg.no_odometry_after_s:
            pending, self.pending = self.pending, []
            for r in pending:
                yield self.place(r, self.inc.pose, self.inc.var_xy())

    def place(self, ev: RangeEvent, rel, rel_var: float) -> RangeRecord:
        """The range on the latest keyframe at offset ``rel`` whose isotropic position
        variance is ``rel_var``; its stated sigma when given, else the current estimate (a
        factor keeps the sigma it was made with)."""
        sigma = ev.sigma * self.range_noise.stated_factor if ev.sigma else self.range_noise.sigma
        sigma_eff = math.sqrt(sigma ** 2 + rel_var)
        return RangeRecord(len(self.kf_pose) - 1, ev.anchor, np.array(rel[:2]), float(ev.range), sigma_eff,
                           float(ev.t), ev.sigma if ev.sigma else None, None if ev.sigma else sigma,
                           sigma if ev.sigma else None)

    def finish(self, t_last: float):
        yield from self.flush(force=True)
        if self.kf_pose and (self.inc.distance > 0 or self._ev and self._ev.last()[0] > self.kf_t[-1]):
            yield self.new_keyframe(t_last)

    # ------------------------------------------------------------------ keyframes
    def _first_keyframe(self, t: float) -> None:
        self.kf_t.append(t)
        self.kf_pose.append(self.start.copy())
        self.inc = Increment()
        self.on_first_keyframe(t)

    def new_keyframe(self, t: float) -> BetweenRecord:
        i = len(self.kf_pose)
        rel, cov = self.inc.pose, self.inc.cov
        f2 = self.ocfg.sigma_floor ** 2
        cov[0, 0] += f2
        cov[1, 1] += f2
        cov[2, 2] += f2
        self.kf_t.append(t)
        self.kf_pose.append(compose(self.kf_pose[-1], self.inc.xyt))
        self._step.append(rel)
        base = self.kf_cov if self.kf_cov is not None else self.start_cov
        self.kf_cov = full(carried(upper(base), self.inc.xyt)) + cov
        self.distance += self.inc.distance
        self.inc = Increment()
        return BetweenRecord(i - 1, i, rel, cov)

    def sensor_xy(self, k: int, offset) -> np.ndarray:
        return compose(self.kf_pose[k], (offset[0], offset[1], 0.0))[:2]

    def sensor_positions(self, recs) -> np.ndarray:
        """(N, 2) sensor positions of range records at the current keyframe poses."""
        return sensor_positions(self.kf_pose.array(), recs)

    # ------------------------------------------------------------------ outputs
    def pose_now(self, kf_cov: np.ndarray | None = None):
        """(pose, covariance) of the latest keyframe composed with the odometry since, or None.
        ``kf_cov``: the latest keyframe's covariance when known better than the prediction."""
        if not self.kf_pose:
            return None
        pose = compose(self.kf_pose[-1], self.inc.xyt)
        if self.range_only and self.t_range is not None:  # carried forward at the track's velocity
            pose[:2] += self.velocity() * max(0.0, self.t_range - self.kf_t[-1])
        if not (math.isfinite(pose[0]) and math.isfinite(pose[1]) and math.isfinite(pose[2])):
            return None
        base = kf_cov if kf_cov is not None else self.kf_cov if self.kf_cov is not None else self.start_cov
        n, q = carried(upper(base), self.inc.xyt), self.inc.c6
        return pose, full((n[0] + q[0], n[1] + q[1], n[2] + q[2], n[3] + q[3], n[4] + q[4], n[5] + q[5]))

    def final_trajectory(self) -> Trajectory:
        if not self.kf_pose:
            return Trajectory.empty()
        P = self.kf_pose.array().copy()
        if not self._ev:
            return Trajectory(np.array(self.kf_t), P)
        E = self._ev.array()
        ev_t = np.ascontiguousarray(E[:, 0])
        k = E[:, 1].astype(np.int64)
        rel = np.ascontiguousarray(E[:, 2:5])
        fwd = compose_many(P[k], rel)
        # Blend with the pose reached backwards from the next keyframe, so the path is
        # continuous where a keyframe's correction would otherwise jump.
        has_next = k + 1 < len(P)
        out = fwd.copy()
        if np.any(has_next):
            kn = k[has_next]
            step = self._step.array()[kn]
            back = compose_many(P[kn + 1], between_many(step, rel[has_next]))
            kf_t = np.asarray(self.kf_t, dtype=float)  # an array('d'), or a robot's view (robots.py)
            t0, t1 = kf_t[kn], kf_t[kn + 1]
            w = np.clip((ev_t[has_next] - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)
            f = fwd[has_next]
            dth = (back[:, 2] - f[:, 2] + np.pi) % (2 * np.pi) - np.pi
            out[has_next, :2] = (1 - w)[:, None] * f[:, :2] + w[:, None] * back[:, :2]
            out[has_next, 2] = (f[:, 2] + w * dth + np.pi) % (2 * np.pi) - np.pi
        t = np.concatenate([[self.kf_t[0]], ev_t])
        poses = np.vstack([P[:1], out])
        ok = np.all(np.isfinite(poses), axis=1)
        return Trajectory(t[ok], poses[ok])

    def nbytes(self) -> int:
        """Bytes of the outputs that grow with the log by design (for benchmarks)."""
        return len(self._ev) * 40 + len(self.kf_t) * 56
