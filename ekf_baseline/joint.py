"""The EKF of several robots in one state: every placed robot's block [x, y, theta, v, w], the
range calibration and the shared anchors (``JointEKF``, the ``ekf`` estimator when the source
names several robots before the stream; ``rosam.estimators.make_estimator``).

Each robot is a ``RobotPart`` of its own (prediction from its own odometry or the
constant-velocity model, its odometry noise factor, median pre-filter, range consistency,
trajectory) and goes through the one-robot EKF's very steps (``EKF._dispatch``): its ranges
update its block, the anchor and the calibration, and an anchor that joins from any robot's
ranges (known, surveyed on that robot's path, or unknown) serves all. The ranges' noise (R,
the stated sigmas' factor) is learnt from every robot's innovations together: one radio.

The frame: the first robot named with a stated start (else the first named) has block 0 and
fixes the frame as one robot does (its start, or the start its known anchors fix). Every other
robot joins the state, as it first appears, with
- its stated start (``context.start_poses``), judged against 3+ known anchors as one robot's
  is (contradicted, its block starts again from the anchors' start, its held events replayed);
- else, with 3+ known anchors, the start they fix (``StartHold``, as for one robot);
- else from its ranges to the anchors already in the state (``rosam.core.placement``: a fix,
  and its own dead-reckoned path turned until its ranges fit, joining when that heading's
  sigma is under ``start.place_heading_sigma``, in rad). Until then its events only serve the
  placement; they are counted per robot (``events_unplaced``), and in the run's stats for a
  robot never placed.

A range between two placed robots is one scalar update on both blocks (each predicted to its
time), gated on its NIS like an anchor's and suspended when a pair's ranges persistently
disagree with the state; one with a robot not (yet) in the state is counted
(``inter_robot_ranges_waiting``). Process noise of the shared entries is added once per time,
not once per robot's prediction (``_step_noise``).
"""
from __future__ import annotations

import math

import numpy as np

from rosam.core.estimator import Estimate, EstimatorStats
from rosam.core.events import Event, OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.placement import Placement
from rosam.core.source import EstimatorContext
from rosam.core.trajectory import Trajectory

from .consistency import RangeConsistency
from .ekf import EKF, MIN_KNOWN_FOR_START, start_cov
from .models import range_model
from .robot import ROBOT, RobotPart
from .snapshot import AnchorSnapshot
from .start import Start, StartHold, check_record, contradiction_record, judge_start, start_record

PAIR = "robot-to-robot"  # the calibration's key for ranges between robots: the global pair, if any


def _finite(ev: Event) -> bool:
    if isinstance(ev, OdometryEvent):
        return all(map(math.isfinite, (ev.dx, ev.dy, ev.dtheta)))
    return isinstance(ev, RangeEvent) and math.isfinite(ev.range) and ev.range >= 0.0


def can_share_frame(context: EstimatorContext, robots: list) -> bool:
    """Several robots can always share the state: one without a stated start is placed from the
    known anchors, else from the anchors already mapped (one never placed is counted)."""
    return len(robots) > 1


class JointEKF(EKF):
    many_robots = True

    def __init__(self, config=None, context: EstimatorContext | None = None, robots: list | None = None):
        context = context or EstimatorContext()
        named = list(robots or [])
        stated = dict(context.start_poses)
        lead = next((r for r in named if r in stated), named[0] if named else None)
        super().__init__(config, context.for_robot(lead))
        self._stated = stated
        self._known = self.known_anchors(context)
        self._finite = context.finite
        self.robot.robot = lead
        self.robot.prediction.step_noise = self._step_noise
        self._parts: dict = {lead: self.robot}  # the robots in the state
        self._holds: dict = {}  # robot -> StartHold or Placement: not in the state yet
        self._checks: dict = {}  # robot -> StartHold judging its stated start
        if self.hold is not None:
            self._holds[lead], self.hold = self.hold, None
        if self._check is not None:
            self._checks[lead], self._check = self._check, None
        self._order: list = []  # the robots seen, in the order they appeared
        self._appeared: dict = {}  # robot -> the time of its first event
        self._held_events: dict = {}  # robot -> events taken by its start hold
        self._robot_stats: dict = {}
        c = self.cfg.consistency
        self.pairs = RangeConsistency(c.window, c.median_ratio_max, c.enabled, c.persist_windows)
        self._t_noise: float | None = None  # the shared entries have their process noise up to here
        self._mask_key: tuple = ()
        self._mask = np.zeros(0, dtype=bool)

    # ------------------------------------------------------------------ intake
    def _route(self, event: Event) -> None:
        if isinstance(event, RobotRangeEvent):
            self._robot_range(event)
            return
        r = event.robot
        if r not in self._order:
            self._arrive(r)
        if r in self._holds:
            self._hold_robot(r, event)
            return
        part = self._parts[r]
        st = self.stats
        used, rejected = st.ranges_used, st.ranges_rejected
        self._dispatch(event, part)
        s = self._stats(r)
        s.ranges_used += st.ranges_used - used
        s.ranges_rejected += st.ranges_rejected - rejected
        check = self._checks.get(r)
        if check is not None:
            found = check.add(event)
            if found is not None:
                del self._checks[r]
                self._judge(r, part, found)

    def _arrive(self, r) -> None:
        """Robot ``r``'s first event: into the state at its stated start, or held until placed."""
        self._order.append(r)
        self._appeared[r] = self._t
        if r in self._parts or r in self._holds:
            return  # the frame's robot, made with the filter
        pose = self._stated.get(r)
        hold, check = self._start_holds(self._known, stated=pose is not None)
        if pose is not None:
            self._join(r, np.array([pose[0], pose[1], pose[2], 0.0, 0.0]), start_cov(self.cfg.start))
            if check is not None:
                self._checks[r] = check
        elif hold is not None:
            self._holds[r] = hold
        else:
            s = self.cfg.start
            self._holds[r] = Placement(s.place_span_s, s.window_s, s.place_heading_sigma)

    def _join(self, r, x: np.ndarray, P: np.ndarray) -> RobotPart:
        """Robot ``r``'s block appended to the state, with no cross terms."""
        i = self.kf.grow(x, P)
        part = RobotPart(self.kf, self.cfg, float(x[2]), spill=not self._finite, at=i,
                         step_noise=self._step_noise, robot=r)
        self._parts[r] = part
        return part

    def _hold_robot(self, r, event: Event) -> None:
        hold = self._holds[r]
        if isinstance(hold, Placement):
            self._count(r, "events_unplaced")
            if _finite(event):  # a NaN in its dead reckoning would place it at NaN
                hold.add(event)
            if len(self.anchors.index) < MIN_KNOWN_FOR_START or not hold.due():
                return
            sigma = max(self.range_sigma.sigma, self.cfg.noise.range_sigma)
            placed = hold.place(self._mapped(), self._corrected, sigma)
            if placed is None:
                return
            del self._holds[r]
            pose, cov = placed
            if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))):
                return
            part = self._join(r, np.array([pose[0], pose[1], pose[2], 0.0, 0.0]), start_cov(self.cfg.start))
            self._placed_cov(part, cov)
            part.prediction.t_pose = event.t
            part.track.append(event.t, pose)
            self._stats(r).extra["placed_after_s"] = float(event.t - self._appeared[r])
            return
        self._held_events[r] = self._held_events.get(r, 0) + 1
        start = hold.add(event)
        if start is None:
            return
        del self._holds[r]
        lost = self._held_events.pop(r) - len(start.held)  # before the hold's first fix
        if lost > 0:
            self._stats(r).extra["events_unplaced"] = self._stats(r).extra.get("events_unplaced", 0) + lost
        part = self._parts.get(r) or self._join(r, np.zeros(ROBOT), start_cov(self.cfg.start))
        self._stats(r).extra["start_from_ranges"] = start_record(start)
        self._start_robot(start, part)

    def _placed_cov(self, part: RobotPart, cov: np.ndarray) -> None:
        """A placed robot's covariance. The placement's fit takes the mapped anchors and the
        robot's own dead-reckoned path as exact, so it is over-sure: on sim:multirobot (seeds
        0-5, 5 robots) its positions were off by up to 4 of its sigmas and its headings by up to
        11 (0.01 rad claimed, 0.1 rad off). The robot joins knowing no more than the map can
        tell it: its position with the mean mapped anchor's covariance added (a shift of every
        anchor shifts the fix by as much), its heading with at least the sigma it was admitted
        at (start.place_heading_sigma), no cross terms; its ranges then fix its own pose before
        they move the map. (Cross terms to the anchors through the mean, J = [I I ...] / N, as a
        surveyed anchor joins with the robot's, let the new robot's ranges move the map
        instead: every robot's ATE 5-28 % worse on seeds 0-2, 3 robots.)"""
        kf, a = self.kf, part.at
        anchors = np.mean([kf.P[i:i + 2, i:i + 2] for i in self.anchors.index.values()], axis=0)
        kf.P[a:a + 2, a:a + 2] = cov[:2, :2] + anchors
        kf.P[a + 2, a + 2] = max(float(cov[2, 2]), self.cfg.start.place_heading_sigma ** 2)

    def _judge(self, r, part: RobotPart, found: Start) -> None:
        """Robot ``r``'s stated start against the known anchors' own, as one robot's: when they
        contradict it, its block starts again (a fresh part, its track so far dropped) from the
        anchors' start with the held events replayed. The shared anchors keep what its ranges
        gave them meanwhile: known anchors (the check needs 3) move little."""
        pose = part.track.pose_at(found.t)
        if pose is None:
            return
        m, contradicted = judge_start(found, pose, self.cfg.start)
        self._stats(r).extra["start_check"] = check_record(found, m)
        if not contradicted:
            return
        record = dict(contradiction_record(self._stated.get(r, pose), found, m), robot=r)
        self._stats(r).extra["start_pose_contradicted"] = self.stats.extra["start_pose_contradicted"] = record
        fresh = RobotPart(self.kf, self.cfg, found.heading, spill=not self._finite, at=part.at,
                          step_noise=self._step_noise, robot=r)
        self.kf.decorrelate(part.at, ROBOT, start_cov(self.cfg.start))
        self._parts[r] = fresh
        if part is self.robot:
            self.robot = fresh
        self._start_robot(found, fresh)

    # ------------------------------------------------------------------ ranges between robots
    def _robot_range(self, ev: RobotRangeEvent) -> None:
        a, b = self._placed(ev.robot), self._placed(ev.other)
        if a is None or b is None or a is b:
            self._count(ev.robot, "inter_robot_ranges_waiting", total=True)  # a robot not in the state (yet)
            return
        if not (math.isfinite(ev.range) and ev.range >= 0.0):
            self._count(ev.robot, "inter_robot_ranges_rejected", total=True)
            return
        x_before = self.kf.x.copy()
        try:
            self._update_pair(ev, a, b)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError, ZeroDivisionError):
            self.stats.solver_recoveries += 1
        if not np.isfinite(self.kf.x).all():
            self.kf.x = x_before  # never emit NaN
            self.stats.solver_recoveries += 1

    def _update_pair(self, ev: RobotRangeEvent, a: RobotPart, b: RobotPart) -> None:
        """One scalar update on both robots' positions (and the range calibration), each robot
        predicted to the range's time; the gate and the consistency as for an anchor's range."""
        for part in (a, b):
            if part.prediction.t_pose is None:
                part.prediction.t_pose = ev.t
            part.prediction.to_time(ev.t)
        kf, ia, ib = self.kf, a.at, b.at
        ic, s, c = self.calibration.lookup(PAIR)
        h, d_a, d_b, d_cal = range_model(kf.x[ia:ia + 2], kf.x[ib:ib + 2], s, c, self.cfg.numerics.distance_floor)
        idx, H = np.array([ia, ia + 1, ib, ib + 1]), np.concatenate([d_a, d_b])
        if ic is not None:
            idx, H = np.concatenate([idx, [ic, ic + 1]]), np.concatenate([H, d_cal])
        sigma = ev.sigma if ev.sigma is not None and math.isfinite(ev.sigma) and ev.sigma > 0.0 else None
        R = (sigma * self.stated_factor.sigma if sigma else self.range_sigma.sigma) ** 2
        y = float(ev.range) - h
        S = kf.innovation_variance(idx, H, R)
        self.y, self.S, self.nis = y, S, y * y / S
        pair = f"{ev.robot}-{ev.other}"
        self.pairs.add(pair, y, self.nis, act=sigma is not None or self.cfg.consistency.suspend_adaptive)
        gate = self.cfg.gate.nis_max
        if self.pairs.suspended(pair) or (gate > 0.0 and self.nis > gate):
            self.accepted = False
            self._count(ev.robot, "inter_robot_ranges_rejected", total=True)
            self._count(ev.other, "inter_robot_ranges_rejected")
            return
        self.accepted = kf.update(idx, H, y, R)
        if not self.accepted:
            return
        self._count(ev.robot, "inter_robot_ranges_used", total=True)
        self._count(ev.other, "inter_robot_ranges_used")
        self._odometry_learnt(a, np.array([d_a[0], d_a[1], 0.0]))
        self._odometry_learnt(b, np.array([d_b[0], d_b[1], 0.0]))
        self._after_update(a, b)
        for part in (a, b):
            if not part.prediction.has_odometry:
                part.track.append(ev.t, kf.x[part.at:part.at + 3])

    # ------------------------------------------------------------------ the shared state
    def _step_noise(self, pred, steps: float, t: float) -> np.ndarray:
        """The variance a prediction of ``steps`` to ``t`` adds: the predicted robot's own
        entries their per-step Q for its steps, the shared entries (anchors, calibration) theirs
        for the time since any robot last moved the clock on, other robots' blocks none (their
        own predictions add it). One robot predicted alone adds exactly the one-robot Q."""
        kf = self.kf
        q = kf.q_free()
        rate = self.cfg.noise.predict_rate_hz
        shared = steps if self._t_noise is None else max(t - self._t_noise, 0.0) * rate
        self._t_noise = t if self._t_noise is None else max(self._t_noise, t)
        out = q * shared
        out[self._robot_mask()] = 0.0
        a = pred.at
        out[a:a + ROBOT] = steps * q[a:a + ROBOT]
        return out

    def _robot_mask(self) -> np.ndarray:
        key = (self.kf.n, tuple(p.at for p in self._parts.values()))
        if key != self._mask_key:
            self._mask = np.zeros(self.kf.n, dtype=bool)
            for p in self._parts.values():
                self._mask[p.at:p.at + ROBOT] = True
            self._mask_key = key
        return self._mask

    def _removed(self, i: int, k: int) -> None:
        super()._removed(i, k)
        for part in self._parts.values():
            part.removed(i, k)
            part.consistency.retain(self.anchors.index)

    def _mapped(self) -> dict:
        x = self.kf.x
        return {a: (float(x[i]), float(x[i + 1])) for a, i in self.anchors.index.items()}

    def _corrected(self, anchor: str, z: float) -> float:
        _, s, b = self.calibration.lookup(anchor)
        return (z - b) / s if s > 0 else z

    # ------------------------------------------------------------------ many robots
    def _stats(self, r) -> EstimatorStats:
        s = self._robot_stats.get(r)
        if s is None:
            s = self._robot_stats[r] = EstimatorStats()
        return s

    def _count(self, r, key: str, total: bool = False) -> None:
        """One more ``key`` for robot ``r`` (and, ``total``, for the run)."""
        for s in (self._stats(r), self.stats) if total else (self._stats(r),):
            s.extra[key] = s.extra.get(key, 0) + 1

    def _placed(self, r) -> RobotPart | None:
        """Robot ``r``'s part when it is in the state and has appeared, else None."""
        return self._parts.get(r) if r in self._order and r not in self._holds else None

    def robots(self) -> list:
        return list(self._order)

    def estimate_of(self, r) -> Estimate | None:
        with self._lock:
            part = self._placed(r)
            if part is None or self._t is None or part.prediction.t_pose is None:
                return None
            x, P, a = self.kf.x, self.kf.P, part.at
            return Estimate(t=self._t, pose=x[a:a + 3].copy(), cov=P[a:a + 3, a:a + 3].copy(),
                            anchors=AnchorSnapshot(self.anchors.index, x, P),  # type: ignore[arg-type]  # a read-only Mapping
                            calibration=self.calibration.estimate(), pending=dict(self.anchors.pending))

    def estimate(self) -> Estimate | None:
        return self.estimate_of(self._order[0]) if self._order else None

    def final_trajectory_of(self, r) -> Trajectory:
        part = self._parts.get(r) if r in self._order else None
        return Trajectory.empty() if part is None else part.track.trajectory()

    def final_trajectory(self) -> Trajectory:
        return self.final_trajectory_of(self._order[0]) if self._order else Trajectory.empty()

    def refined_of(self, r) -> Trajectory | None:
        return None  # a filter has no refine

    def stats_of(self, r) -> EstimatorStats:
        return self._stats(r)

    def finish(self) -> None:
        super().finish()
        with self._lock:
            st = self.stats.extra
            st["robots"] = len(self._order)
            never = [r for r in self._order if r not in self._parts]
            unplaced = sum(self._stats(r).extra.get("events_unplaced", 0) for r in never)
            if unplaced:
                st["events_unplaced"] = unplaced  # robots never placed: their events were not used
            for r, part in self._parts.items():
                if r not in self._order:
                    continue
                s = self._stats(r).extra
                if part.odom_scale.samples:
                    s["odometry_noise_factor"] = float(part.odom_scale.factor)
                s["range_consistency"] = part.consistency.report()
            st["inter_robot_consistency"] = self.pairs.report()
