"""Range-only tracking (no odometry, anchors known): each estimator's online position error
against truth, on a sim scenario, both ways a user would run it.

    .venv/bin/python scripts/bench_range_only.py [--scenario dwm1001] [--seeds 0] [--no-live]

`run`: the source through the shared runner (as `rosam run sim:NAME`), the pose after every
range. `live`: the scenario written by the virtual device (`rosam sim-device --format dwm1001`:
anchors at 2 m, the tag at 0.3 m, 3-D ranges, anchor positions in the lines) to a pty, read by
`rosam live`'s loop in real time, the pose after every line, against the truth on the live
clock. The error is unaligned (rosam.metrics.position_errors): the known anchors fix the frame,
and a pose that trails the tag counts. Live runs take the scenario's duration in real time.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from rosam.config import load_config
from rosam.core.source import GroundTruth
from rosam.core.trajectory import Trajectory
from rosam.metrics import Rigid2D, position_errors
from rosam.pipeline import run_pipeline

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_live_latency beside it

NAMES = ["rosam", "ekf"]


def summary(traj: Trajectory, gt: GroundTruth) -> tuple[float, float, int]:
    _, e = position_errors(traj, gt, Rigid2D.identity())
    return float(np.median(e)), float(np.percentile(e, 90)), len(e)


def run_path(spec: str, config) -> dict[str, tuple]:
    res = run_pipeline(spec, NAMES, config, refine=False, progress=False)
    gt = res.source.meta.ground_truth
    return {n: summary(r.online.trajectory(), gt) for n, r in res.result.runs.items()}


def live_path(spec: str, config, fmt: str = "dwm1001") -> dict[str, tuple]:
    from bench_live_latency import on_device  # the one virtual-device harness, beside this script

    # As a user would start it: no start pose, the anchors from the device's lines.
    bank, dev = on_device(spec, NAMES, fmt, config, as_user=True, odometry=False, keep_poses=True)
    gt = GroundTruth(trajectory=dev.ground_truth_on_live_clock())
    out = {}
    for n in NAMES:
        mine = [p for p in bank.poses if p["estimator"] == n]
        traj = Trajectory(np.array([p["t"] for p in mine]), np.array([[p["x"], p["y"], p["theta"]] for p in mine]))
        out[n] = summary(traj, gt)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="dwm1001")
    ap.add_argument("--seeds", default="0", help="comma-separated sim seeds (default 0)")
    ap.add_argument("--no-live", action="store_true", help="only the runner's path")
    args = ap.parse_args()
    config = load_config()
    print(f"{'source':28} {'path':5} {'estimator':9} {'median m':>9} {'p90 m':>7} {'poses':>6}")
    for seed in [int(s) for s in args.seeds.split(",")]:
        spec = f"sim:{args.scenario}?seed={seed}"
        paths = [("run", run_path)] + ([] if args.no_live else [("live", live_path)])
        for label, fn in paths:
            for n, (med, p90, count) in fn(spec, config).items():
                print(f"{spec:28} {label:5} {n:9} {med:9.3f} {p90:7.3f} {count:6d}", flush=True)


if __name__ == "__main__":
    main()
