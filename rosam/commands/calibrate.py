"""`rosam calibrate range|odometry SOURCE`: the EKF's R and Q from a recording, printed as
TOML to paste into a config (the seed's calibration recipes, ekf_baseline/calibration.py)."""
from __future__ import annotations

import math
import sys

from rosam.core.errors import RosamError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="estimate range noise R or odometry noise Q from a recording; prints TOML",
        description="Estimate the EKF's noise settings from a recording and print them as TOML for "
                    "a config file. SOURCE is any source spec (log:FILE, sim:NAME?k=v, ...); a plain "
                    "path is read as log:PATH.")
    kinds = p.add_subparsers(dest="what", metavar="WHAT")
    r = kinds.add_parser("range", help="R and bias from ranges recorded standing still at a known distance")
    r.add_argument("source", help="recording of a static robot (log:FILE, sim:..., or a path)")
    r.add_argument("--distance", "-d", type=float, required=True, help="true robot-anchor distance (m)")
    r.add_argument("--anchor", help="use only this anchor id (default: every anchor, one row each)")
    o = kinds.add_parser("odometry", help="q_xy and q_theta from an odometry drift recording")
    o.add_argument("source", help="a straight drive and an in-place rotation (log:FILE, sim:..., or a path)")
    o.add_argument("--distance", "-d", type=float,
                   help="true length of the straight drive (m); needed when the source has no ground truth")
    o.add_argument("--angle-deg", type=float,
                   help="true in-place rotation (degrees); needed when the source has no ground truth")
    o.add_argument("--window", type=float, default=1.0,
                   help="with ground truth: dead-reckoning window (s) (default 1)")
    for q in (r, o):
        q.add_argument("--config", metavar="FILE", help="TOML file overriding the defaults")
    p.set_defaults(func=main)
    p.set_defaults(parser=p)


def _events(spec: str, config_path):
    from rosam.config import load_config
    from rosam.core.stream import checked_events
    from rosam.sources import SOURCES, open_source, split_spec

    cfg = load_config(config_path)
    if split_spec(spec)[0] not in SOURCES:
        spec = f"log:{spec}"
    src = open_source(spec, cfg)
    events = list(checked_events(src, src.problems, cfg.input))
    if src.problems:
        print(f"# rosam: {src.problems.total()} bad input record(s) skipped: {src.problems.summary()}",
              file=sys.stderr)
    return cfg, src, events


def valid_truth(gt):
    """The ground truth the metrics use: poses before ``valid_from`` are unreliable
    (Plaza2's first 225) and made `calibrate odometry plaza2` print q_xy = 1.07, 50x the default."""
    from rosam.core.errors import SourceError
    from rosam.core.trajectory import Trajectory

    traj = gt.trajectory
    if gt.valid_from is not None:
        keep = traj.t >= gt.valid_from
        if keep.sum() < 2:
            raise SourceError("fewer than 2 ground-truth poses after the source's valid_from")
        traj = Trajectory(traj.t[keep], traj.poses[keep])
    poses = traj.poses.copy()
    poses[:, 2] += heading_offset(traj)
    return Trajectory(traj.t, poses)


def heading_offset(traj) -> float:
    """How far the direction of travel is from the truth's own heading, as a circular mean
    over moving steps. Plaza2's shipped GT heading is off by pi (the source now turns it; another
    truth may be too): dead reckoning started from it drove backwards, and that (not the invalid
    first poses: 1.07 -> 1.10) made q_xy 50x too big."""
    import numpy as np

    d = np.diff(traj.xy, axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > 0.02
    if moving.sum() < 10:
        return 0.0
    diff = np.arctan2(d[moving, 1], d[moving, 0]) - traj.poses[:-1][moving, 2]
    return float(np.arctan2(np.sin(diff).mean(), np.cos(diff).mean()))


def main(args) -> int:
    if args.what == "range":
        return _range(args)
    if args.what == "odometry":
        return _odometry(args)
    args.parser.print_help()
    return 2


def _range(args) -> int:
    from ekf_baseline.calibration import range_noise
    from rosam.core.events import RangeEvent

    if not (math.isfinite(args.distance) and args.distance > 0.0):
        raise RosamError(f"--distance must be a positive number of metres, got {args.distance}")
    _, _, events = _events(args.source, args.config)
    by_anchor: dict[str, list[float]] = {}
    for ev in events:
        if isinstance(ev, RangeEvent) and (args.anchor is None or ev.anchor == args.anchor):
            by_anchor.setdefault(ev.anchor, []).append(ev.range)
    if not by_anchor:
        which = f" to anchor {args.anchor}" if args.anchor else ""
        raise RosamError(f"no ranges{which} in {args.source}")
    rows = [range_noise(a, r, args.distance) for a, r in sorted(by_anchor.items()) if len(r) >= 2]
    if not rows:
        raise RosamError(f"need at least 2 ranges per anchor in {args.source}")
    print(f"# rosam calibrate range {args.source} --distance {args.distance:g}")
    print("# anchor       n     mean_m    std_m  robust_std_m  outliers   bias_m")
    for n in rows:
        print(f"# {n.anchor:<10} {n.n:5d} {n.mean:10.4f} {n.std:8.4f} {n.robust_std:13.4f} {n.outliers:9d} {n.bias:+8.4f}")
    moving = [n.anchor for n in rows if n.robust_std > 0.5]
    if moving:
        print(f"# warning: spread over 0.5 m for anchor(s) {', '.join(moving)}: was the robot standing still?")
    few = [n.anchor for n in rows if n.n < 100]
    if few:
        print(f"# note: fewer than the seed's 100 static ranges for anchor(s) {', '.join(few)}")
    var = sum(n.variance * (n.n - 1) for n in rows) / max(sum(n.n - 1 for n in rows), 1)
    bias = sum(n.bias * n.n for n in rows) / sum(n.n for n in rows)
    print("[ekf.noise]")
    print(f"range_sigma = {math.sqrt(var):.4f}  # R = {var:.6f} m^2")
    print(f"# mean bias {bias:+.4f} m: an offset the EKF's range calibration (offset state) learns;")
    print("# recording at two or more distances separates an offset from a scale error.")
    return 0


def _odometry(args) -> int:
    import numpy as np

    from ekf_baseline.calibration import odometry_noise_from_drives, odometry_noise_from_reference
    from rosam.core.events import OdometryEvent

    cfg, src, events = _events(args.source, args.config)
    od = np.array([(e.t, e.distance, e.dheading) for e in events if isinstance(e, OdometryEvent)])
    if len(od) < 3:
        raise RosamError(f"no odometry (or fewer than 3 events) in {args.source}")
    rate = cfg.ekf.noise.predict_rate_hz
    gt = src.meta.ground_truth
    if args.distance is not None or args.angle_deg is not None:
        angle = math.radians(args.angle_deg) if args.angle_deg is not None else None
        q = odometry_noise_from_drives(od, args.distance, angle, rate)
    elif gt is not None and len(gt.trajectory) > 1:
        if not (args.window > 0.0):
            raise RosamError(f"--window must be positive, got {args.window}")
        q = odometry_noise_from_reference(od, valid_truth(gt), rate, args.window)
        off = heading_offset(gt.trajectory)
        if abs(off) > 0.1:
            print(f"# the truth's heading is {off:+.2f} rad from its direction of travel: corrected", file=sys.stderr)
    else:
        raise RosamError(f"{args.source} has no ground truth: give --distance (true length of the "
                         "straight drive, m) and/or --angle-deg (true in-place rotation)")
    if q.q_xy is None and q.q_theta is None:
        raise RosamError(f"could not estimate odometry drift from {args.source}: {q.detail or 'no straight drive or rotation found'}")
    print(f"# rosam calibrate odometry {args.source} ({q.detail})")
    print(f"# per prediction step at predict_rate_hz = {rate:g}")
    print("[ekf.noise]")
    if q.q_xy is not None:
        print(f"q_xy = {q.q_xy:.5f}")
    if q.q_theta is not None:
        print(f"q_theta = {q.q_theta:.5f}")
    return 0
