"""Placing a robot in the frame of an estimate of several robots (the smoother's window, the
joint EKF's state) from its ranges to the anchors already mapped: where it is (a fix on its
latest ranges, ``rosam.core.trilateration``) and, with odometry, which way it faces (its own
dead-reckoned path turned until its ranges agree with the map,
``rosam.core.heading.start_misfit``). The robot joins once the heading's sigma, from that fit,
is below ``heading_sigma``: an angle, so the rule is the same in a room and on a kilometre
field. Until then its events are kept (``fix_window_s`` of ranges count for the fix, the last
``span_s`` for the heading) and nothing else. Numpy only, so both estimators use it.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from .events import Event, OdometryEvent, RangeEvent
from .heading import start_misfit
from .se2 import between, compose, integrate
from .trilateration import StartFinder


class Placement:
    def __init__(self, span_s: float, fix_window_s: float, heading_sigma: float, every_s: float = 1.0):
        self.span_s, self.fix_window_s, self.heading_sigma, self.every_s = span_s, fix_window_s, heading_sigma, every_s
        self.pose = np.zeros(3)  # dead-reckoned in the robot's own frame
        self.ranges: deque = deque()  # (t, anchor, z, own pose at t)
        self.has_odometry = False
        self.t: float | None = None
        self._tried: float | None = None

    def add(self, ev: Event) -> None:
        self.t = ev.t
        if isinstance(ev, OdometryEvent):
            self.has_odometry = True
            self.pose = integrate(self.pose, ev)
        elif isinstance(ev, RangeEvent):
            self.ranges.append((ev.t, ev.anchor, float(ev.range), self.pose.copy()))
        while self.ranges and ev.t - self.ranges[0][0] > self.span_s:
            self.ranges.popleft()

    def due(self) -> bool:
        """Tried again after every_s of data (a fit costs a heading search)."""
        return self.t is not None and (self._tried is None or self.t - self._tried >= self.every_s)

    def place(self, anchors: dict, corrected, range_sigma: float):
        """(pose now, 3x3 covariance) in the map's frame, or None when not yet determined.
        ``anchors``: id -> (x, y) of mapped anchors; ``corrected(anchor, z)``: the range with
        the map's calibration taken out."""
        self._tried = self.t
        rs = [(t, a, corrected(a, z), p) for t, a, z, p in self.ranges if a in anchors]
        if len({a for _, a, _, _ in rs}) < 3:
            return None
        fix = self._newest_fix(anchors, rs, range_sigma)
        if fix is None or not np.all(np.isfinite(fix.xy)):
            return None
        q_f = rs[-1][3]  # the own pose at the newest range: the fix is of about then
        cov = np.zeros((3, 3))
        cov[:2, :2] = np.asarray(fix.cov, dtype=float)
        if not self.has_odometry:  # nothing to turn: no heading to find
            cov[2, 2] = math.pi ** 2
            return np.array([fix.xy[0], fix.xy[1], 0.0]), cov
        rel = np.array([between(q_f, p)[:2] for _, _, _, p in rs])
        A = np.array([anchors[a] for _, a, _, _ in rs], dtype=float)
        z = np.array([z for _, _, z, _ in rs])
        m = start_misfit(fix.xy, np.asarray(fix.xy) + rel, A, z, range_sigma)
        if m is None or not m.turn_sigma <= self.heading_sigma:
            return None
        at_fix = np.array([fix.xy[0] + m.shift[0], fix.xy[1] + m.shift[1], m.turn])
        cov[:2, :2] = m.shift_cov + cov[:2, :2]
        cov[2, 2] = m.turn_sigma ** 2
        return compose(at_fix, between(q_f, self.pose)), cov

    def _newest_fix(self, anchors: dict, rs: list, range_sigma: float):
        """The fix on the newest ranges that give one: the one a StartFinder fed every range
        would end with, found from the newest back (a fit is the cost; the first that holds
        ends the search)."""
        for i in range(len(rs) - 1, -1, -1):
            t_i = rs[i][0]
            finder = StartFinder(anchors, window_s=self.fix_window_s, range_sigma=range_sigma)
            window = [r for r in rs[:i + 1] if t_i - r[0] <= self.fix_window_s]
            for n, (t, a, z, _) in enumerate(window):
                fix = finder.add(RangeEvent(t, a, z), fit=n == len(window) - 1)
            if fix is not None:
                return fix
        return None
