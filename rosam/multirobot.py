"""Several robots in one stream: the protocol an estimator of many robots follows, and
``PerRobot``, which gives it to any estimator of one robot by running one copy per robot.

Events name their robot (``RangeEvent.robot``, ``OdometryEvent.robot``; None in a stream of
one robot that names none). An estimator of many robots answers, besides the one-robot
protocol (which then speaks for its first robot), ``robots()``, ``estimate_of(robot)``,
``final_trajectory_of(robot)``, ``refined_of(robot)`` and ``stats_of(robot)``; the runner
records each robot's online trajectory from ``estimate_of`` and the metrics score each robot.

``PerRobot`` is what runs when an estimator has no joint form (dead reckoning always), or when
the robots are not named before the stream (the smoother's and the EKF's joint forms need them
named): each robot is estimated alone from its own events, with its
own gauge and its own copy of the anchors, and robot-to-robot ranges cannot be used (they are
counted, and the run warns). With one robot it is the estimator itself: every call goes to the
one copy, so a one-robot stream gives exactly the one-robot figures.
"""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

from rosam.core.estimator import Estimate, Estimator, EstimatorStats
from rosam.core.events import Event, RobotRangeEvent
from rosam.core.trajectory import Trajectory


def robot_of(event: Event) -> str | None:
    """The robot an event belongs to (a robot-to-robot range: the one that measured it)."""
    return event.robot


@runtime_checkable
class ManyRobots(Protocol):
    def robots(self) -> list[str | None]:
        """The robots seen so far, in the order they appeared."""

    def estimate_of(self, robot: str | None) -> Estimate | None:
        """``robot``'s current estimate (its pose; the anchors as this estimator has them)."""

    def final_trajectory_of(self, robot: str | None) -> Trajectory:
        """``robot``'s final trajectory."""

    def refined_of(self, robot: str | None) -> Trajectory | None:
        """``robot``'s refined trajectory after ``refine()``, else None."""

    def stats_of(self, robot: str | None) -> EstimatorStats:
        """What ``robot``'s own events cost and gave (ranges used, rejected, ...)."""


def _sum_stats(parts: list[EstimatorStats], extra: dict) -> EstimatorStats:
    out = EstimatorStats()
    for s in parts:
        out.ranges_used += s.ranges_used
        out.ranges_rejected += s.ranges_rejected
        out.events_dropped += s.events_dropped
        out.solver_recoveries += s.solver_recoveries
        for k, v in s.extra.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and isinstance(out.extra.get(k, 0), (int, float)):
                out.extra[k] = out.extra.get(k, 0) + v
            elif isinstance(v, list):
                out.extra.setdefault(k, [])
                if isinstance(out.extra[k], list):
                    out.extra[k] += [m for m in v if m not in out.extra[k]][:5]
            else:
                out.extra.setdefault(k, v)  # a verdict (refine skipped, ...): the first robot's
    out.extra.update(extra)
    return out


class PerRobot:
    """One copy of a one-robot estimator per robot, each fed its robot's events only.

    ``make(robot)`` builds the copy of ``robot`` (its own start pose when the source gives
    one). The first copy is built at once, so a bad configuration fails before the stream; it
    serves the first robot that appears, whatever its id."""

    def __init__(self, name: str, make: Callable[[str | None], Estimator], robots: list[str] | None = None):
        self.name = name
        self._make = make
        self._first = make(robots[0] if robots else None)
        self._members: dict[str | None, Estimator] = {}
        self._known = list(robots or [])
        self.robot_ranges_dropped = 0
        self.uses_ranges = getattr(self._first, "uses_ranges", True)

    # ------------------------------------------------------------------ one-robot protocol
    @property
    def stats(self) -> EstimatorStats:
        members = list(self._members.values()) or [self._first]
        if len(members) == 1 and not self.robot_ranges_dropped:
            return members[0].stats
        extra = {"robots": len(members)}
        if self.robot_ranges_dropped:
            extra["robot_ranges_dropped"] = self.robot_ranges_dropped
        return _sum_stats([m.stats for m in members], extra)

    def process(self, event: Event) -> None:
        if isinstance(event, RobotRangeEvent):
            self.robot_ranges_dropped += 1  # one robot's estimator has no use for another's pose
            return
        self._member(robot_of(event)).process(event)

    def _member(self, robot: str | None) -> Estimator:
        m = self._members.get(robot)
        if m is None:
            m = self._first if not self._members else self._make(robot)
            self._members[robot] = m
        return m

    @property
    def first(self) -> Estimator:
        """The copy of the first robot (of a stream of one robot: the estimator)."""
        return self._lead()

    def _lead(self) -> Estimator:
        return next(iter(self._members.values()), self._first)

    def estimate(self) -> Estimate | None:
        return self._lead().estimate()

    def finish(self) -> None:
        for m in self._members.values() or [self._first]:
            m.finish()

    def final_trajectory(self) -> Trajectory:
        return self._lead().final_trajectory()

    def __getattr__(self, attr):
        # refine and calibration exist on some estimators only: hasattr() must tell
        if attr in ("refine",) and hasattr(self.__dict__.get("_first"), attr):
            return self._refine
        raise AttributeError(attr)

    def _refine(self) -> Trajectory:
        self._refined = {r: getattr(m, "refine")() for r, m in self._members.items()}
        return self._refined.get(next(iter(self._members), None), Trajectory.empty())

    # ------------------------------------------------------------------ many robots
    def robots(self) -> list[str | None]:
        return list(self._members)

    def member(self, robot: str | None) -> Estimator | None:
        return self._members.get(robot)

    def estimate_of(self, robot: str | None) -> Estimate | None:
        m = self._members.get(robot)
        return None if m is None else m.estimate()

    def final_trajectory_of(self, robot: str | None) -> Trajectory:
        m = self._members.get(robot)
        return Trajectory.empty() if m is None else m.final_trajectory()

    def refined_of(self, robot: str | None) -> Trajectory | None:
        return getattr(self, "_refined", {}).get(robot)

    def stats_of(self, robot: str | None) -> EstimatorStats:
        m = self._members.get(robot)
        return EstimatorStats() if m is None else m.stats
