"""Several robots in one estimate against each robot alone, on the same data (issue 23).

    .venv/bin/python scripts/bench_multirobot.py [--quick] [-e rosam|ekf] [--json FILE]

Per case: the joint run (`rosam run SPEC`, every robot, robot-to-robot ranges used) and one
run per robot of the very same events (`SPEC&robot=ID`). It prints, per robot, online and
final ATE joint / alone (each robot aligned on its own), the online median error for tag
tracking, the joint ATE under one alignment against the mean per-robot ATE, and the
whole-run cost (online pass + refine, in-process wall time) joint / sum of the one-robot
runs. The runs of one case are interleaved in one process, so a loaded machine slows them
alike; quote the ratios, not the seconds. ``-e ekf``: the same for the EKF (the joint-state
EKF against one EKF per robot).
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys

import numpy as np

from rosam.config import Config
from rosam.metrics import ate
from rosam.metrics_robots import robot_truth
from rosam.pipeline import run_pipeline

CASES = [f"sim:multirobot?seed={s}&n_robots={n}" for n in (3, 5) for s in (0, 1, 2)] + \
        [f"sim:tags?seed={s}" for s in (0, 1, 2)]
QUICK = ["sim:multirobot?seed=0&n_robots=2&duration_s=40", "sim:tags?seed=0&n_tags=2&duration_s=30"]


def _median_error(traj, gt) -> float | None:
    if gt is None or traj is None or len(traj) < 3:
        return None
    _, T = ate(traj, gt)
    keep = gt.scored(traj.t)
    if not np.any(keep):
        return None
    return float(np.median(np.linalg.norm(T.apply(traj.xy[keep]) - gt.trajectory.positions_at(traj.t[keep]), axis=1)))


def _cost(run) -> float:
    return float(run.wall_s + (run.refine_s or 0.0))


def case(spec: str, name: str = "rosam") -> dict:
    joint = run_pipeline(spec, [name], Config(), progress=False)
    jrun, jm = joint.result.runs[name], joint.metrics["estimators"][name]
    gt = joint.source.meta.ground_truth
    robots, cost_alone = {}, 0.0
    for r in joint.source.meta.robots:
        alone = run_pipeline(f"{spec}&robot={r}", [name], Config(), progress=False)
        arun, am = alone.result.runs[name], alone.metrics["estimators"][name]
        cost_alone += _cost(arun)
        mine = jm["robots"][r]
        robots[r] = {
            "online": [mine["ate_online_m"], am["ate_online_m"]],
            "final": [mine["ate_final_m"], am["ate_final_m"]],
            "online_median": [_median_error(jrun.robots[r].online.trajectory(), robot_truth(gt, r)),
                              _median_error(arun.online.trajectory(), alone.source.meta.ground_truth)],
            "inter_robot_ranges_used": mine["inter_robot_ranges_used"],
        }
    per = [v["final"][0] for v in robots.values() if v["final"][0] is not None]
    return {"spec": spec, "robots": robots, "joint_final": jm["ate_final_m"],
            "mean_robot_final": statistics.fmean(per) if per else None,
            "cost_joint_s": _cost(jrun), "cost_alone_s": cost_alone}


def _ratio(a, b) -> float:
    return a / b if a is not None and b else math.nan


def report(rows: list[dict]) -> None:
    print(f"{'case':44} {'robot':>5} {'online j/a':>17} {'final j/a':>17} {'median j/a':>10} {'rr':>5}")
    for row in rows:
        for r, v in row["robots"].items():
            on, fi, md = v["online"], v["final"], v["online_median"]
            print(f"{row['spec']:44} {r:>5} {on[0]:.3f}/{on[1]:.3f} ({_ratio(*on):.2f}) "
                  f"{fi[0]:.3f}/{fi[1]:.3f} ({_ratio(*fi):.2f}) {_ratio(*md):10.2f} {v['inter_robot_ranges_used']:5d}")
        print(f"{'':44} joint ATE {row['joint_final']:.3f} m = {_ratio(row['joint_final'], row['mean_robot_final']):.2f} "
              f"x mean per robot; cost {row['cost_joint_s']:.1f} s / {row['cost_alone_s']:.1f} s alone = "
              f"{_ratio(row['cost_joint_s'], row['cost_alone_s']):.2f} x")
    worst_on = max(_ratio(*v["online"]) for row in rows for v in row["robots"].values())
    worst_fi = max(_ratio(*v["final"]) for row in rows for v in row["robots"].values())
    costs = [_ratio(row["cost_joint_s"], row["cost_alone_s"]) for row in rows]
    print(f"worst per-robot online ratio {worst_on:.2f}, final {worst_fi:.2f}; "
          f"cost ratio median {statistics.median(costs):.2f}, max {max(costs):.2f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="two short cases (checks the script works)")
    p.add_argument("-e", "--estimator", default="rosam", choices=("rosam", "ekf"), help="the estimator (default rosam)")
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    rows = []
    for spec in QUICK if args.quick else CASES:
        rows.append(case(spec, args.estimator))
        print(f"done {spec}", file=sys.stderr, flush=True)
    report(rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
