"""Dead reckoning: integrate odometry only, every component of each body-frame increment. It
proves the plumbing and is the floor that every other estimator must beat (Plaza1 1.47 m ATE,
Plaza2 15.8 m; 0.000 m on the GOATS PyFG logs, whose ground truth is their own odometry chain)."""
from __future__ import annotations

import numpy as np

from rosam.core.estimator import Estimate, EstimatorStats
from rosam.core.se2 import integrate
from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext
from rosam.core.trajectory import Trajectory, TrajectoryRecorder


def dead_reckoned_ranges(events, start_pose, seconds: float | None = None):
    """Each range with the dead-reckoned robot position at it: (RangeEvent, xy copy), over
    the first ``seconds`` of ``events`` (all when None). What anchor multilateration is fed."""
    pose = np.array(start_pose if start_pose is not None else (0.0, 0.0, 0.0), dtype=float)
    t0 = None
    for ev in events:
        t0 = ev.t if t0 is None else t0
        if seconds is not None and ev.t - t0 > seconds:
            return
        if isinstance(ev, OdometryEvent):
            pose = integrate(pose, ev)
        elif isinstance(ev, RangeEvent):
            yield ev, pose[:2].copy()


class DeadReckoning:
    name = "deadreckoning"
    uses_ranges = False  # so "used none of the ranges" is not said of it (rosam.checks)

    def __init__(self, config=None, context: EstimatorContext | None = None):
        context = context or EstimatorContext()
        self.stats = EstimatorStats()
        self._pose = np.array(context.start_pose if context.start_pose else (0.0, 0.0, 0.0), dtype=float)
        self._t: float | None = None
        self._track = TrajectoryRecorder(spill=not context.finite)  # live: rows on disk

    def process(self, event: Event) -> None:
        if self._t is not None and event.t < self._t:
            self.stats.events_dropped += 1
            return
        if self._t is None and isinstance(event, RangeEvent):
            self._track.append(event.t, self._pose)  # the start pose, known before any motion
        if isinstance(event, OdometryEvent):
            self._pose = integrate(self._pose, event)
            self._track.append(event.t, self._pose)
        self._t = event.t

    def estimate(self) -> Estimate | None:
        if self._t is None:
            return None
        return Estimate(t=self._t, pose=self._pose.copy())

    def finish(self) -> None:
        pass

    def final_trajectory(self) -> Trajectory:
        return self._track.trajectory()
