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
"""
from __future__ import annotations

import math
from typing import Iterable, TextIO

import numpy as np

from rosam.core.events import Event, OdometryEvent, RangeEvent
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


def write_pyfg(source: Source, out: TextIO, events: Iterable[Event] | None = None,
               range_sigma: float = 0.1) -> tuple[int, dict[str, str]]:
    """Write ``source`` as PyFG. Returns (events written, anchor id -> landmark name)."""
    meta = source.meta
    evs = [e for e in (source if events is None else events) if _finite(e)]
    gt = meta.ground_truth
    pose = np.array(meta.start_pose if meta.start_pose is not None else (0.0, 0.0, 0.0), dtype=float)
    t0 = evs[0].t if evs else 0.0
    poses = [(t0, pose.copy())]  # (time, dead-reckoned pose)
    edges: list = []
    ranges: list = []
    first_at: dict = {}
    for ev in evs:
        if isinstance(ev, OdometryEvent):
            pose = integrate(pose, ev)
            poses.append((ev.t, pose.copy()))
            edges.append(ev)
        else:
            k = len(poses) - 1
            first_at.setdefault(ev.anchor, poses[k][1][:2].copy())
            ranges.append((k, ev))
    known = {a.id: a for a in meta.known_anchors}
    names = landmark_names(list(known) + [r.anchor for _, r in ranges]
                           + (list(gt.anchors) if gt is not None else []))
    lines = []
    gt_poses = _truth_at(gt, [t for t, _ in poses])
    for k, (t, p) in enumerate(poses):
        x, y, th = gt_poses[k] if gt_poses is not None else p
        lines.append(f"VERTEX_SE2 {_num(t)} A{k} {_num(x)} {_num(y)} {_num(th)}")
    for aid, lm in names.items():
        if gt is not None and aid in gt.anchors:
            xy = gt.anchors[aid]
        elif aid in known:
            xy = (known[aid].x, known[aid].y)
        else:
            xy = first_at.get(aid, (0.0, 0.0))
        lines.append(f"VERTEX_XY {lm} {_num(xy[0])} {_num(xy[1])}")
    if meta.start_pose is not None:
        sx, sy, sth = meta.start_pose
        c = START_COV
        lines.append(f"VERTEX_SE2:PRIOR {_num(t0)} A0 {_num(sx)} {_num(sy)} {_num(sth)} "
                     f"{_num(c[0])} 0.0 0.0 {_num(c[1])} 0.0 {_num(c[2])}")
    for a in meta.known_anchors:
        v = a.sigma * a.sigma
        lines.append(f"VERTEX_XY:PRIOR {_num(t0)} {names[a.id]} {_num(a.x)} {_num(a.y)} {_num(v)} 0.0 {_num(v)}")
    for k, ev in enumerate(edges):
        cov = ev.cov if ev.cov is not None else model_covariance(ev)
        lines.append(f"EDGE_SE2 {_num(ev.t)} A{k} A{k + 1} {_num(ev.dx)} {_num(ev.dy)} {_num(ev.dtheta)} {_upper(cov)}")
    for k, ev in ranges:
        s = ev.sigma if ev.sigma is not None else range_sigma
        lines.append(f"EDGE_RANGE {_num(ev.t)} A{k} {names[ev.anchor]} {_num(ev.range)} {_num(s * s)}")
    out.write("\n".join(lines) + ("\n" if lines else ""))
    return len(evs), names


def _truth_at(gt, times):
    """Ground-truth poses interpolated at ``times`` (held at the truth's ends), or None."""
    if gt is None or len(gt.trajectory) == 0:
        return None
    return gt.trajectory.poses_at(np.asarray(times, dtype=float))


def _finite(ev: Event) -> bool:
    vals = [ev.t, ev.range] if isinstance(ev, RangeEvent) else [ev.t, ev.dx, ev.dy, ev.dtheta]
    return all(math.isfinite(v) for v in vals)
