"""Write any finite source as a PyFG text factor graph (``rosam export SOURCE --format pyfg``),
so CORA and other range-aided SLAM tools can solve rosam's logs and live recordings.

One robot ``A``: pose ``A0`` at the first event, ``A{k}`` after the k-th odometry event, an
``EDGE_SE2`` between consecutive poses, an ``EDGE_RANGE`` from the pose current at each range to
its anchor (landmark ``L{id}``; ids that are not integers are numbered in order of first use and
the mapping is returned). Floats are written in shortest round-trip form, so reading the file
back with ``pyfg:`` gives the very same times and values.

What the format needs and a source may not say:
- an odometry event without a covariance gets ``ODOM_MODEL``'s: per axis sigma = fraction of the
  step's length + a floor, heading sigma likewise from the turn and the length (the simulator's
  default wheel-noise model, diagonal);
- a range without a sigma gets ``range_sigma`` (the ``[ekf.noise] range_sigma`` setting by default);
- every pose needs a ``VERTEX_SE2`` and every landmark a ``VERTEX_XY``: ground truth when the
  source has it (interpolated at the pose's time, held at its ends); otherwise the dead-reckoned pose, and for a landmark its known (surveyed)
  position, else the dead-reckoned robot position at its first range. Such placeholders are
  what PyFG files of real logs hold too (the GOATS files' poses are their odometry chain).
Known anchors become ``VERTEX_XY:PRIOR`` (isotropic covariance sigma^2) and the source's start
pose a ``VERTEX_SE2:PRIOR`` on ``A0`` (covariance ``START_COV``).

Several robots (events that name two or more, or a range between robots): each robot its own
chain, as CORA names them (robot ``B``: ``B0`` at its first event, ...; an id that is not letters,
or is ``L``, gets the next free letter, ``robot_prefixes``), its truth from ``GroundTruth.robots``,
its start pose (``start_poses``) a prior on its first pose, and a range between two robots an
``EDGE_RANGE`` between their current poses, the measuring robot's first.
"""
from __future__ import annotations

import math
from typing import Iterable, TextIO

import numpy as np

from rosam.core.events import Event, OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.se2 import integrate
from rosam.core.source import Source

# (fraction of the step length, floor) for dx, dy; (fraction of |dtheta|, rad per m, floor) for dtheta
ODOM_MODEL = {"xy": (0.05, 0.001), "theta": (0.05, 0.02, 0.002)}
START_COV = (1e-6, 1e-6, 1e-8)  # a start pose is the gauge: known, not estimated


def model_covariance(ev: OdometryEvent) -> tuple:
    d = math.hypot(ev.dx, ev.dy)
    frac, floor = ODOM_MODEL["xy"]
    fh, per_m, floor_h = ODOM_MODEL["theta"]
    sxy = frac * d + floor
    sth = fh * abs(ev.dtheta) + per_m * d + floor_h
    return ((sxy * sxy, 0.0, 0.0), (0.0, sxy * sxy, 0.0), (0.0, 0.0, sth * sth))


def _num(v: float) -> str:
    return repr(float(v))


def _upper(cov) -> str:
    return " ".join(_num(cov[i][j]) for i in range(3) for j in range(i, 3))


def landmark_names(ids: Iterable[str]) -> dict[str, str]:
    """anchor id -> PyFG landmark name: ``L{id}`` for integer ids, else ``L{n}`` numbered after them."""
    ids = list(dict.fromkeys(ids))
    taken = {int(i) for i in ids if i.isdigit() and str(int(i)) == i}
    out, n = {}, 0
    for i in ids:
        if i.isdigit() and str(int(i)) == i:
            out[i] = f"L{i}"
            continue
        while n in taken:
            n += 1
        out[i], n = f"L{n}", n + 1
    return out


LETTERS = "ABCDEFGHIJKMNOPQRSTUVWXYZ"  # no L: the landmark letter


def robot_prefixes(ids: Iterable[str | None]) -> dict:
    """robot id -> PyFG pose prefix: an id of letters (not ``L``) keeps itself; others (``r1``,
    a tag's ``0``, None) take the next free letter, in sorted order, so any caller that knows
    the same robots gets the same names."""
    ids = sorted(set(ids), key=lambda r: (r is None, str(r)))
    out = {r: r for r in ids if isinstance(r, str) and r.isascii() and r.isalpha() and r != "L"}
    free = (p for p in list(LETTERS) + [a + b for a in LETTERS for b in LETTERS] if p not in out.values())
    return {r: out[r] if r in out else next(free) for r in ids}


class _Track:
    """One robot's chain: pose ``{prefix}0`` at its first event (its start pose, else the
    origin), then one after each odometry event, dead-reckoned."""

    def __init__(self, prefix: str, t0: float, start):
        self.prefix, self.start = prefix, start
        self.poses = [(t0, np.array(start if start is not None else (0.0, 0.0, 0.0), dtype=float))]
        self.edges: list[OdometryEvent] = []

    def move(self, ev: OdometryEvent) -> None:
        self.poses.append((ev.t, integrate(self.poses[-1][1], ev).copy()))
        self.edges.append(ev)

    @property
    def current(self) -> str:
        return f"{self.prefix}{len(self.poses) - 1}"


def _robots_of(ev: Event) -> tuple:
    return (ev.robot, ev.other) if isinstance(ev, RobotRangeEvent) else (ev.robot,)


def write_pyfg(source: Source, out: TextIO, events: Iterable[Event] | None = None,
               range_sigma: float = 0.1) -> tuple[int, dict[str, str], dict]:
    """Write ``source`` as PyFG. Returns (events written, anchor id -> landmark name, robot id ->
    pose prefix: empty for one robot)."""
    meta = source.meta
    evs = [e for e in (source if events is None else events) if _finite(e)]
    gt = meta.ground_truth
    t0 = evs[0].t if evs else 0.0
    first: dict = {}
    for e in evs:
        for r in _robots_of(e):
            first.setdefault(r, e.t)
    multi = len(first) > 1 or any(isinstance(e, RobotRangeEvent) for e in evs)
    if multi:
        tracks = {r: _Track(p, first[r], meta.start_poses.get(r)) for r, p in robot_prefixes(first).items()}
        truth = {r: gt.robots.get(r) if gt is not None else None for r in tracks}
        track_of = lambda r: tracks[r]  # noqa: E731
    else:  # one robot, A, whatever its events call it: the file as it always was
        one = _Track("A", t0, meta.start_pose)
        tracks, truth = {None: one}, {None: gt.trajectory if gt is not None else None}
        track_of = lambda r: one  # noqa: E731
    ranges: list = []  # (from pose, anchor id or None, to pose or None, event)
    first_at: dict = {}
    for ev in evs:
        if isinstance(ev, OdometryEvent):
            track_of(ev.robot).move(ev)
        elif isinstance(ev, RangeEvent):
            tr = track_of(ev.robot)
            first_at.setdefault(ev.anchor, tr.poses[-1][1][:2].copy())
            ranges.append((tr.current, ev.anchor, None, ev))
        else:
            ranges.append((tracks[ev.robot].current, None, tracks[ev.other].current, ev))
    known = {a.id: a for a in meta.known_anchors}
    names = landmark_names(list(known) + [a for _, a, _, _ in ranges if a is not None]
                           + (list(gt.anchors) if gt is not None else []))
    lines = []
    for r, tr in tracks.items():
        gt_poses = _truth_at(truth[r], [t for t, _ in tr.poses])
        for k, (t, p) in enumerate(tr.poses):
            x, y, th = gt_poses[k] if gt_poses is not None else p
            lines.append(f"VERTEX_SE2 {_num(t)} {tr.prefix}{k} {_num(x)} {_num(y)} {_num(th)}")
    for aid, lm in names.items():
        if gt is not None and aid in gt.anchors:
            xy = gt.anchors[aid]
        elif aid in known:
            xy = (known[aid].x, known[aid].y)
        else:
            xy = first_at.get(aid, (0.0, 0.0))
        lines.append(f"VERTEX_XY {lm} {_num(xy[0])} {_num(xy[1])}")
    c = START_COV
    for tr in tracks.values():
        if tr.start is not None:
            sx, sy, sth = tr.start
            lines.append(f"VERTEX_SE2:PRIOR {_num(tr.poses[0][0])} {tr.prefix}0 {_num(sx)} {_num(sy)} {_num(sth)} "
                         f"{_num(c[0])} 0.0 0.0 {_num(c[1])} 0.0 {_num(c[2])}")
    for a in meta.known_anchors:
        v = a.sigma * a.sigma
        lines.append(f"VERTEX_XY:PRIOR {_num(t0)} {names[a.id]} {_num(a.x)} {_num(a.y)} {_num(v)} 0.0 {_num(v)}")
    for tr in tracks.values():
        for k, ev in enumerate(tr.edges):
            cov = ev.cov if ev.cov is not None else model_covariance(ev)
            lines.append(f"EDGE_SE2 {_num(ev.t)} {tr.prefix}{k} {tr.prefix}{k + 1} {_num(ev.dx)} {_num(ev.dy)} "
                         f"{_num(ev.dtheta)} {_upper(cov)}")
    for pose, anchor, other, ev in ranges:
        s = ev.sigma if ev.sigma is not None else range_sigma
        lines.append(f"EDGE_RANGE {_num(ev.t)} {pose} {names[anchor] if other is None else other} "
                     f"{_num(ev.range)} {_num(s * s)}")
    out.write("\n".join(lines) + ("\n" if lines else ""))
    return len(evs), names, ({r: tr.prefix for r, tr in tracks.items()} if multi else {})


def _truth_at(truth, times):
    """Ground-truth poses interpolated at ``times`` (held at the truth's ends), or None."""
    if truth is None or len(truth) == 0:
        return None
    return truth.poses_at(np.asarray(times, dtype=float))


def _finite(ev: Event) -> bool:
    vals = [ev.t, ev.dx, ev.dy, ev.dtheta] if isinstance(ev, OdometryEvent) else [ev.t, ev.range]
    return all(math.isfinite(v) for v in vals)
