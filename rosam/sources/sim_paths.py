"""Closed paths for the simulated robot, and the time law that drives along them.

A trajectory family gives a closed control polygon in the field; it is smoothed by corner
cutting (Chaikin, i.e. a quadratic B-spline: no overshoot, continuous heading, as a
differential-drive robot needs), resampled at a fixed arc-length step, and driven at a
constant speed that slows down in tight turns so the turn rate stays bounded. The robot
laps the closed path for the whole run, so every run ends near where it started and the
loop-closure indicator applies.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FAMILIES = ("s", "zigzag", "loop", "lawnmower", "random")

_STEP_M = 0.02  # arc-length resampling step


# Each family takes the field's extent along x (fx) and y (fy): a square field has fx == fy
# and gives the very same polygon as before the field could be a rectangle.


def _lissajous_s(fx: float, fy: float, margin: float) -> np.ndarray:
    """An S across the field and its mirror back (a 1:2 Lissajous figure-eight): it runs
    between the anchors and around every corner, so each anchor is seen from several sides
    (no mirror ambiguity) and the robot turns both ways (heading is observable)."""
    u = np.linspace(0.0, 2.0 * np.pi, 2000, endpoint=False)
    cx, cy, a, b = fx / 2.0, fy / 2.0, fx / 2.0 + margin, fy / 2.0 + margin / 2.0
    return np.column_stack([cx + a * np.sin(u), cy + b * np.sin(2.0 * u)])


def _zigzag(fx: float, fy: float, margin: float, teeth: int = 3) -> np.ndarray:
    """Zig-zag across the field, then back with the opposite phase (a braid)."""
    n = 2 * teeth + 1
    x = np.linspace(-margin, fx + margin, n)
    lo, hi = -1.5 * margin, fy + 1.5 * margin  # the spline reaches ~margin
    forward = np.column_stack([x, np.where(np.arange(n) % 2 == 0, lo, hi)])
    back = np.column_stack([x[::-1], np.where(np.arange(n) % 2 == 0, hi, lo)])
    return np.vstack([forward, back[1:-1]])


def _loop(fx: float, fy: float, margin: float) -> np.ndarray:
    """A rounded square (superellipse) round the field, clearing the corner anchors: each
    anchor is seen from every side."""
    u = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    cx, cy, ax, ay = fx / 2.0, fy / 2.0, fx / 2.0 + margin, fy / 2.0 + margin
    cu, su = np.cos(u), np.sin(u)
    return np.column_stack([cx + ax * np.sign(cu) * np.sqrt(np.abs(cu)), cy + ay * np.sign(su) * np.sqrt(np.abs(su))])


def _lawnmower(fx: float, fy: float, margin: float, lanes: int) -> np.ndarray:
    """Back-and-forth lanes across the field, then back to the start along the outside.
    An even lane count makes the last lane end on the start side."""
    lanes = max(2, lanes if lanes > 0 else 6)
    lanes += lanes % 2
    ys = np.linspace(0.0, fy, lanes)
    pts = []
    for i, y in enumerate(ys):
        xs = (-margin, fx + margin) if i % 2 == 0 else (fx + margin, -margin)
        pts += [(xs[0], y), (xs[1], y)]
    pts += [(-2.0 * margin, fy + margin / 2.0), (-2.0 * margin, -margin / 2.0)]
    return np.array(pts, dtype=float)


def _random(fx: float, fy: float, margin: float, waypoints: int, rng: np.random.Generator) -> np.ndarray:
    high = fx + margin if fx == fy else np.array([fx + margin, fy + margin])
    return rng.uniform(-margin, high, size=(max(3, waypoints), 2))


def _chaikin_closed(p: np.ndarray) -> np.ndarray:
    """Cut corners until every segment is shorter than the resampling step, so the
    polyline is the quadratic B-spline itself (no heading kinks, true curvature)."""
    while True:
        q = np.roll(p, -1, axis=0)
        if np.hypot(*(q - p).T).max() <= _STEP_M:
            return p
        p = np.stack([0.75 * p + 0.25 * q, 0.25 * p + 0.75 * q], axis=1).reshape(-1, 2)


def control_polygon(family: str, field: float, margin: float, lanes: int, waypoints: int,
                    rng: np.random.Generator, field_y: float | None = None) -> np.ndarray:
    """``field``: the extent along x; ``field_y`` along y (None: a square field)."""
    fx, fy = field, field if field_y is None else field_y
    if family == "s":
        return _lissajous_s(fx, fy, margin)
    if family == "zigzag":
        return _chaikin_closed(_zigzag(fx, fy, margin))
    if family == "loop":
        return _loop(fx, fy, margin)
    if family == "lawnmower":
        return _chaikin_closed(_lawnmower(fx, fy, margin, lanes))
    if family == "random":
        return _chaikin_closed(_random(fx, fy, margin, waypoints, rng))
    raise ValueError(f"unknown trajectory family '{family}'")


@dataclass
class LoopPath:
    """A closed path resampled at fixed arc length, with its time law for one lap.

    ``s``, ``x``, ``y``, ``heading`` have N+1 samples, the last closing the loop
    (heading unwrapped, so it ends at the start heading plus the lap's total turn);
    ``lap_t`` is the time at which each sample is reached during one lap.
    """

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    lap_t: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def lap_time(self) -> float:
        return float(self.lap_t[-1])

    @property
    def lap_turn(self) -> float:
        return float(self.heading[-1] - self.heading[0])

    def poses_at(self, t: np.ndarray) -> np.ndarray:
        """True (x, y, heading) at times ``t`` (heading unwrapped across laps)."""
        t = np.asarray(t, dtype=float)
        lap = np.floor(t / self.lap_time)
        tau = t - lap * self.lap_time
        s = np.interp(tau, self.lap_t, self.s)
        return np.column_stack([
            np.interp(s, self.s, self.x),
            np.interp(s, self.s, self.y),
            np.interp(s, self.s, self.heading) + lap * self.lap_turn,
        ])

    def positions_at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        tau = t - np.floor(t / self.lap_time) * self.lap_time
        s = np.interp(tau, self.lap_t, self.s)
        return np.column_stack([np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)])


def _resample_closed(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    closed = np.vstack([p, p[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(16, int(np.ceil(cum[-1] / _STEP_M)))
    s = np.linspace(0.0, cum[-1], n + 1)
    xy = np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])
    return s, xy


def _look_ahead_max(v: np.ndarray, width: int) -> np.ndarray:
    """Largest value within ``width`` samples either side (periodic): the robot slows down
    before a turn, not in it."""
    padded = np.concatenate([v[-width:], v, v[:width]])
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * width + 1).max(axis=1)


def build_path(polygon: np.ndarray, speed: float, max_turn_rate: float) -> LoopPath:
    """Resample, compute heading and curvature, and time one lap at ``speed`` capped so that
    speed * curvature never exceeds ``max_turn_rate`` (a robot slows down in tight turns)."""
    s, xy = _resample_closed(polygon)
    pts = xy[:-1]
    d = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)  # periodic central difference
    head = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    closing = (np.arctan2(d[0, 1], d[0, 0]) - head[-1] + np.pi) % (2 * np.pi) - np.pi
    head = np.concatenate([head, [head[-1] + closing]])
    ds = np.diff(s)
    curvature = np.abs(np.diff(head)) / ds
    curvature = _look_ahead_max(curvature, int(round(0.3 / _STEP_M)))
    v = np.minimum(speed, max_turn_rate / np.maximum(curvature, 1e-9))
    lap_t = np.concatenate([[0.0], np.cumsum(ds / v)])
    return LoopPath(s=s, x=xy[:, 0], y=xy[:, 1], heading=head, lap_t=lap_t)


GOLDEN = 0.6180339887498949  # phase steps that never bring two robots back to one start


def place_polygon(polygon: np.ndarray, index: int, fx: float, fy: float) -> np.ndarray:
    """Robot ``index``'s own version of a closed path in a field [0, fx] x [0, fy] shared by
    several robots (robot 0 keeps it as it is): transposed (odd robots, scaled to the field's
    aspect), turned half round the centre (robots 2, 3, 6, 7, ...), shrunk towards the centre by
    up to 20 %, and started part of the way round, so robots share the field and the anchors but
    not a path or a start."""
    if index == 0:
        return polygon
    frac = (index * GOLDEN) % 1.0
    c = np.array([fx / 2.0, fy / 2.0])
    p = polygon - c
    if index % 2:
        p = p[:, ::-1] * np.array([fx / fy, fy / fx])
    if (index // 2) % 2:
        p = -p
    p = c + (1.0 - 0.2 * frac) * p
    return np.roll(p, -int(round(frac * len(p))), axis=0)
