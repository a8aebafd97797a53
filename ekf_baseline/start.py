"""The start hold: with no start pose but known anchors (live use), the EKF waits for its
start from the ranges.

The position comes from ranges to the known anchors (``StartFinder``: the shared robust
multilateration), the heading from motion (``rosam.core.heading``: the turn of the path
dead-reckoned from the first fix that best explains the ranges measured along it). Ranges
carry no heading, and a filter started far off in heading does not come back by linearised
updates, so the hold lasts until the fixes have moved; the events held meanwhile are then
replayed from the first fix. A robot that does not move within ``hold_max_s`` starts at the
fix with an unknown heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.heading import MIN_HEADING_SIGMA, HeadingFromMotion
from rosam.core.trilateration import StartFinder

from .config import StartConfig


@dataclass
class Start:
    t: float
    xy: np.ndarray
    cov: np.ndarray  # (2, 2)
    heading: float
    sigma_heading: float
    n_anchors: int
    held: list = field(default_factory=list)  # the events to replay from the start


class StartHold:
    """``fit_every_s``: at most one fix per this much data time (0: every range). A fix is a
    robust multilateration over every anchor heard in ``window_s``: 18 ms with 64 known
    anchors, so one per range was 80 a second, 7 s of CPU over the 4 s a check lasted."""

    def __init__(self, known_xy: dict[str, tuple[float, float]], cfg: StartConfig, range_sigma: float,
                 fit_every_s: float = 0.0):
        self.cfg = cfg
        self.fit_every_s = fit_every_s
        self._finder = StartFinder(known_xy, window_s=cfg.window_s, range_sigma=range_sigma)
        self._heading = HeadingFromMotion(cfg.heading_baseline_m, range_sigma)
        self._first: tuple[float, Any] | None = None  # (t, StartFix)
        self._held: list[Event] = []
        self._next_fit = -math.inf  # data time of the next fix

    def add(self, event: Event) -> Start | None:
        """Take one event; returns the start once it is known, else None."""
        if isinstance(event, OdometryEvent):
            if self._first is not None and all(map(math.isfinite, (event.dx, event.dy, event.dtheta))):
                self._held.append(event)
                self._heading.add_odometry(event)
            return None
        if not isinstance(event, RangeEvent):
            return None
        fit = event.t >= self._next_fit
        fix = self._finder.add(event, fit)
        if fit and event.anchor in self._finder.anchors:
            self._next_fit = event.t + self.fit_every_s
        if self._first is None:
            if fix is not None:
                self._first = (event.t, fix)
            return None
        self._held.append(event)
        if event.anchor in self._finder.anchors and math.isfinite(event.range):
            self._heading.add_range(self._finder.anchors[event.anchor], event.range)
        t0, fix0 = self._first
        found = self._heading.estimate(fix0.xy, fix0.cov, fix.xy, fix.cov) if fix is not None else None
        if found is None:
            if event.t - t0 <= self.cfg.hold_max_s:
                return None
            found = (0.0, math.pi)  # never moved: position known, heading not
        return Start(t0, fix0.xy, fix0.cov, found[0], found[1], fix0.n_anchors, self._held)


@dataclass
class StartMisfit:
    """A stated start, dead-reckoned to the hold's first fix, against the start the hold found."""

    turn: float  # rad, the hold's heading minus the stated one
    shift: np.ndarray  # (2,) m, the hold's position minus the stated one
    turn_sigmas: float
    shift_sigmas: float


def start_sigmas(found: Start, pose, cfg: StartConfig) -> StartMisfit:
    """How far a stated start, dead-reckoned to the first fix (``pose``), is from the start the
    hold found, and that in sigmas of the two together."""
    turn = (found.heading - float(pose[2]) + math.pi) % (2.0 * math.pi) - math.pi
    turn_s = abs(turn) / max(math.hypot(found.sigma_heading, cfg.sigma_theta), MIN_HEADING_SIGMA)
    d = np.asarray(found.xy, dtype=float) - np.asarray(pose[:2], dtype=float)
    C = np.asarray(found.cov, dtype=float) + np.eye(2) * cfg.sigma_xy ** 2
    try:
        shift_s = math.sqrt(max(float(d @ np.linalg.solve(C, d)), 0.0))
    except np.linalg.LinAlgError:
        shift_s = 0.0
    return StartMisfit(turn, d, turn_s, shift_s)


def judge_start(found: Start, pose, cfg: StartConfig) -> tuple[StartMisfit, bool]:
    """(the misfit of a stated start dead-reckoned to the hold's first fix, whether the anchors
    contradict it). Only a start whose heading the hold found can be contradicted: a start
    from one fix of the first ranges (no motion, or none it could fit) can be metres off
    under a mirror image or too few anchors (live, 3 anchors: 5 m at "70 sigma"), not enough
    to overrule a pose."""
    m = start_sigmas(found, pose, cfg)
    return m, found.sigma_heading < math.pi and max(m.turn_sigmas, m.shift_sigmas) > cfg.check_sigmas


def start_record(found: Start) -> dict:
    """stats.extra["start_from_ranges"]: where the hold started the robot."""
    return dict(t=found.t, xy=[float(v) for v in found.xy], heading=found.heading,
                sigma_heading=found.sigma_heading, anchors=found.n_anchors)


def check_record(found: Start, m: StartMisfit) -> dict:
    """stats.extra["start_check"]: the stated start against the anchors' own, in sigmas."""
    return {"turn_sigmas": m.turn_sigmas, "shift_sigmas": m.shift_sigmas, "heading_found": found.sigma_heading < math.pi}


def contradiction_record(stated, found: Start, m: StartMisfit) -> dict:
    """stats.extra["start_pose_contradicted"]: the stated start, the one taken, by how much."""
    return {"stated": [float(v) for v in stated], "taken": [float(found.xy[0]), float(found.xy[1]), float(found.heading)],
            "turn_deg": math.degrees(m.turn), "turn_sigmas": m.turn_sigmas,
            "shift_m": float(np.hypot(*m.shift)), "shift_sigmas": m.shift_sigmas}
