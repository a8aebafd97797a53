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
    def __init__(self, known_xy: dict[str, tuple[float, float]], cfg: StartConfig, range_sigma: float):
        self.cfg = cfg
        self._finder = StartFinder(known_xy, window_s=cfg.window_s, range_sigma=range_sigma)
        self._heading = HeadingFromMotion(cfg.heading_baseline_m, range_sigma)
        self._first: tuple[float, Any] | None = None  # (t, StartFix)
        self._held: list[Event] = []
        self._at_first: np.ndarray | None = None  # the caller's position at the first fix

    def add(self, event: Event, at=None) -> Start | None:
        """Take one event; returns the start once it is known, else None.

        ``at``: the position of a filter already running beside the hold (a stated start
        being checked). The fixes must move ``heading_baseline_m`` before they give a
        heading, and the filter's own motion since the first fix says when that can be: so
        after the first ``window_s`` (every range fitted: a first fix that the next round of
        ranges contradicts, a mirror from three anchors, jumps then, and the hold ends with
        no heading as it would fitting every range) and until the filter has moved that far
        (or ``hold_max_s`` passed) the ranges are kept unfitted. A fix per range cost 18 ms
        with 64 known anchors, 7 s of CPU over the 4 s a check lasted. Without ``at`` (the
        hold a filter waits on) every range is fitted."""
        if isinstance(event, OdometryEvent):
            if self._first is not None and all(map(math.isfinite, (event.dx, event.dy, event.dtheta))):
                self._held.append(event)
                self._heading.add_odometry(event)
            return None
        if not isinstance(event, RangeEvent):
            return None
        fit = self._first is None or at is None or self._due(event.t, at)
        fix = self._finder.add(event, fit)
        if self._first is None:
            if fix is not None:
                self._first = (event.t, fix)
                self._at_first = None if at is None else np.array(at[:2], dtype=float)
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

    def _due(self, t: float, at) -> bool:
        """A fix is worth its cost: the first fix is young, the caller moved the baseline,
        or the hold is over."""
        assert self._first is not None
        since = t - self._first[0]
        if self._at_first is None or since <= self.cfg.window_s or since > self.cfg.hold_max_s:
            return True
        return math.hypot(float(at[0]) - self._at_first[0], float(at[1]) - self._at_first[1]) >= self.cfg.heading_baseline_m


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
