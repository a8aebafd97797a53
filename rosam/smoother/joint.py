"""The smoother of several robots: one window over every robot's keyframes, the shared
anchors, and the ranges between robots (``JointSmoother``, the ``rosam`` estimator when the
source names several robots and they can share one frame: see ``can_share_frame``).

Each robot keeps its own track (robots.py: keyframes, odometry or the motion prior, ranges
placed at their own times); their keyframes are numbered in one sequence, so start-up,
window, anchors and refine are the one-robot parts, unchanged. The frame: the robot that
makes the first keyframe (x0) has the gauge prior, as one robot does. Every other robot
joins with a prior on its own first keyframe:
- its stated start pose, when the source states every robot's (one frame for all); or
- with 3+ known anchors, the start the known anchors fix (``StartHold``, as for one robot),
  once the window runs; the heading is then left to the ranges (its prior is wide).
- else, from its ranges to the anchors the window has mapped (rosam.core.placement).
A robot that is silent for over half the lag re-joins the same way, from its dead-reckoned
pose: the window has marginalised its last keyframe by then.

A range between two robots is a factor between each one's newest keyframe, at the offset
of the odometry since (its uncertainty folded into the sigma), robust like the anchor ranges.
It waits for nothing: a range while either robot is not in the window is counted
(``inter_robot_ranges_waiting``) and left out.
"""
from __future__ import annotations

import math

import numpy as np

from rosam.core.estimator import Estimate, EstimatorStats
from rosam.core.events import Event, OdometryEvent, RobotRangeEvent
from rosam.core.placement import Placement
from rosam.core.se2 import integrate
from rosam.core.source import EstimatorContext
from rosam.core.trajectory import Trajectory

from .graph import BetweenRecord, RobotRangeRecord, X, robot_range
from .robots import MultiTrack
from .smoother import Smoother
from .startup import StartHold
from .track import KEYFRAME_SLACK, Track
from .window import SOLVER_ERRORS


def can_share_frame(context: EstimatorContext, robots: list) -> bool:
    """Whether several robots can be placed in one frame: always, for this smoother (a robot
    without a stated start is placed from known anchors, else from the anchors the window has
    mapped; one never placed is counted and warned of)."""
    return len(robots) > 1


class JointSmoother(Smoother):
    many_robots = True

    def __init__(self, config=None, context: EstimatorContext | None = None, robots: list | None = None):
        """``robots``: the ids the source names (make_estimator's signature); each robot's
        track is made as its first event comes."""
        context = context or EstimatorContext()
        super().__init__(config, context)
        self._ctx = context
        self._stated = dict(context.start_poses)
        self._known = {a.id: a for a in context.known_anchors}
        self.start_hold = None  # each robot is held on its own (_arrive)
        self.startup.check_start = False  # a stated start per robot is judged by nothing here
        self._holds: dict = {}  # robot -> StartHold, or None when it cannot be placed
        self._joined: set = set()
        self._robot_stats: dict = {}
        self._marg: dict = {}  # robot -> (keyframe, covariance)
        self._refined = False
        self._t_solved: float | None = None  # the newest keyframe's time at the last update

    def _new_track(self, noise, start, start_cov, spill: bool):
        cfg = self.cfg
        self._noise = noise
        return MultiTrack(lambda robot, s, c: Track(cfg.window, cfg.odometry, noise, s, c, spill=spill))

    # ------------------------------------------------------------------ intake
    def _route(self, event: Event) -> None:
        """The event past the smoother's guard (process): to its robot, held or taken."""
        if isinstance(event, RobotRangeEvent):
            self._robot_range(event)
        else:
            r = event.robot
            if r not in self.track.tracks and r not in self._holds:
                self._arrive(r)
            if r in self._holds:
                self._hold_robot(r, event)
            else:
                self._take(r, event)
        self._t_last = event.t

    def _arrive(self, r) -> None:
        stated = self._stated.get(r, self._ctx.start_pose if not self._stated else None)
        s = self.cfg.startup
        if stated is not None:
            self.track.add_robot(r, np.array(stated, dtype=float), self.first_pose_cov())
        elif len(self._known) >= 3:
            self._holds[r] = StartHold(self.cfg, self._known, self._stats(r))
        elif not self.track.order:  # the first robot without a frame to join: it is the frame
            self.track.add_robot(r, np.zeros(3), self.first_pose_cov())
        else:  # placed from its ranges to the anchors the window has mapped
            self._holds[r] = Placement(self.cfg.window.lag_s, s.window_s, s.place_heading_sigma)
        if self.track.order and self.track.order[0] == r:
            self.startup.heading_known = True  # stated, or the frame's own origin

    def _mapped(self) -> dict:
        an = self.anchors
        return {a: (float(an.xy[a][0]), float(an.xy[a][1])) for a in an.index}

    def _corrected(self, a: str, z: float) -> float:
        s, b = self.anchors.calib[self.anchors.key(a)]
        return (z - b) / s if s > 0 else z

    def _place(self, r, hold: Placement, event: Event) -> None:
        hold.add(event)
        if self.startup.active or self.window.isam is None or len(self.anchors.index) < 3 or not hold.due():
            return
        placed = hold.place(self._mapped(), self._corrected, max(self._noise.sigma, self.cfg.startup.range_sigma))
        if placed is None:
            return
        del self._holds[r]
        self.track.add_robot(r, *placed)
        self.stats_of(r).extra["placed_after_s"] = float(event.t - (self.track.kf_t[0] if len(self.track) else event.t))
        self._take(r, event)

    def _hold_robot(self, r, event: Event) -> None:
        hold = self._holds[r]
        if hold is None:  # nothing to place it from: counted, never estimated
            self._count(r, "events_unplaced")
            return
        if isinstance(hold, Placement):
            self._place(r, hold, event)
            return
        fix = hold.add(event)
        if fix is None or (self.track.order and self.startup.active):
            return  # a robot other than the first joins once the window runs
        start, cov = hold.gauge(*fix)
        del self._holds[r]
        held = hold.held
        if self.track.order:  # a robot joining the window: the part older than half the lag is dead-reckoned
            t_cut = held[-1].t - 0.5 * self.cfg.window.lag_s
            for ev in held:
                if ev.t < t_cut and isinstance(ev, OdometryEvent):
                    start = integrate(start, ev)
            held = [ev for ev in held if ev.t >= t_cut]
        else:
            self.startup.heading_known = False
        self.track.add_robot(r, start, cov)
        for ev in held:
            self._take(r, ev)

    def _take(self, r, event: Event) -> None:
        st = self.stats
        used, rejected = st.ranges_used, st.ranges_rejected
        self.track.current = r
        for rec in self.track.take(r, event):
            self._record(rec)
        if r not in self._joined and len(self.track.tracks[r]):
            self._joined.add(r)
            rec = self.track.start_record(r)
            if rec is not None:
                self._keyframe(rec)
        self._solve_if_due()
        s = self._stats(r)
        s.ranges_used += st.ranges_used - used
        s.ranges_rejected += st.ranges_rejected - rejected

    def _solve_if_due(self) -> None:
        """With odometry, at most one update per keyframe interval of data for all robots
        together (one robot alone updates once per keyframe; N robots updating at each of
        theirs pay N updates of an N-times larger window), the odometry carrying each robot's
        pose between. Without odometry an update at every robot's keyframe: a tag's pose is
        only as good as its last solve (four tags, one update per interval: median error
        up to 13 % above each tag's own run)."""
        if not (self._update_due and self.window.worth_solving()):
            return
        t = self.track.kf_t[-1] if len(self.track) else 0.0
        interval = 0.0 if self.track.range_only else KEYFRAME_SLACK * self.cfg.window.keyframe_s
        if self._t_solved is not None and self.window.isam is not None and t - self._t_solved < interval:
            return
        self._t_solved = t
        super()._solve_if_due()

    def _record(self, rec) -> None:
        if isinstance(rec, BetweenRecord) and rec.i != rec.j and \
                self.track.kf_t[rec.j] - self.track.kf_t[rec.i] > 0.5 * self.cfg.window.lag_s:
            # silent for over half the lag: the window has let its last pose go; re-join
            tr = self.track.tracks[self.track.robot_at(rec.j)]
            rec.i, rec.cv = rec.j, None
            rec.rel = np.array(self.track.kf_pose[rec.j], dtype=float)
            rec.cov = np.array(tr.kf_cov, dtype=float)
        super()._record(rec)

    def _robot_range(self, ev: RobotRangeEvent) -> None:
        a, b = ev.robot, ev.other
        ta, tb = self.track.tracks.get(a), self.track.tracks.get(b)
        if ta is None or tb is None or not len(ta) or not len(tb) or \
                not (self.startup.active or self.window.isam is not None):
            self._count(a, "inter_robot_ranges_waiting")
            return
        sigma = ev.sigma * self._noise.stated_factor if ev.sigma else self._noise.sigma
        sig = math.sqrt(sigma ** 2 + ta.inc.var_xy() + tb.inc.var_xy())
        rec = RobotRangeRecord(self.track.newest_of(a), np.array(ta.inc.xyt[:2]), self.track.newest_of(b),
                               np.array(tb.inc.xyt[:2]), float(ev.range), sig, float(ev.t), self.ranges.noise(sig))
        if self.startup.active:  # into the start-up batch, and the window it seeds
            self.log.robot_ranges.append(rec)
        else:
            self.window.add_factor(rec, robot_range)
            if self.log.keep:
                self.log.robot_ranges.append(rec)
        for r in (a, b):
            self._count(r, "inter_robot_ranges_used")
        self.stats.extra["inter_robot_ranges_used"] = self.stats.extra.get("inter_robot_ranges_used", 0) + 1
        self._update_due = True
        self._solve_if_due()

    def _finish_tracks(self) -> None:
        for r, hold in list(self._holds.items()):  # never fixed: placed as one robot would be
            if isinstance(hold, StartHold) and hold.held:
                del self._holds[r]
                self.track.add_robot(r, *hold.gauge(*hold.without_fix()))
                for ev in hold.held:
                    self._take(r, ev)
        for r in self.track.order:
            self.track.current = r
            for rec in self.track.finish(r, self._t_last):
                self._record(rec)

    # ------------------------------------------------------------------ many robots
    def _stats(self, r) -> EstimatorStats:
        s = self._robot_stats.get(r)
        if s is None:
            s = self._robot_stats[r] = EstimatorStats()
        return s

    def _count(self, r, key: str) -> None:
        s = self._stats(r)
        s.extra[key] = s.extra.get(key, 0) + 1
        if key != "inter_robot_ranges_used":
            self.stats.extra[key] = self.stats.extra.get(key, 0) + 1

    def robots(self) -> list:
        return list(self.track.order) + [r for r in self._holds if r not in self.track.tracks]

    def _marginal(self, r, k: int):
        """Robot ``r``'s newest solved keyframe's marginal, computed once that keyframe is
        solved and kept until ``r`` has a newer one, as a robot alone has it: the updates
        other robots' keyframes bring between move it only through the shared anchors, and a
        marginal costs a window's worth of work (the pose itself is read after every update)."""
        w = self.window
        if w.isam is None or k >= w.n_solved:
            return None
        hit = self._marg.get(r)
        if hit is not None and hit[0] == k:
            return hit[1]
        try:
            cov = w.isam.marginalCovariance(X(k))
        except SOLVER_ERRORS as e:
            self._error(e, solver=True)
            return None
        cov = cov if np.all(np.isfinite(cov)) else None
        self._marg[r] = (k, cov)
        return cov

    def estimate_of(self, r) -> Estimate | None:
        tr = self.track.tracks.get(r)
        if tr is None or not len(tr):
            return None
        now = tr.pose_now(self._marginal(r, self.track.newest_of(r)))
        if now is None:
            return None
        return Estimate(t=self._t_last if self._t_last is not None else 0.0, pose=now[0], cov=self._world_cov(now[0], now[1]),
                        anchors=self.anchors.out, calibration=self.calibration(),
                        pending=self.anchors.init.pending(self.anchors.index))

    def estimate(self) -> Estimate | None:
        return self.estimate_of(self.track.lead_robot) if self.track.order else None

    def final_trajectory_of(self, r) -> Trajectory:
        tr = self.track.tracks.get(r)
        return Trajectory.empty() if tr is None else tr.final_trajectory()

    def final_trajectory(self) -> Trajectory:
        return self.final_trajectory_of(self.track.lead_robot) if self.track.order else Trajectory.empty()

    def refine(self) -> Trajectory:
        out = super().refine()
        self._refined = True
        return out

    def refined_of(self, r) -> Trajectory | None:
        return self.final_trajectory_of(r) if self._refined else None

    def stats_of(self, r) -> EstimatorStats:
        return self._stats(r)
