#!/usr/bin/env python
"""Issue 22's done-when, checked on every sim scenario (3 seeds) and the real logs.

For each (source, seed): dead reckoning, the EKF and the smoother on the same events, and
three rules:
  - harm:   every estimator's online and final ATE <= 1.05 x dead reckoning + 2 cm;
  - behind: where the EKF beats dead reckoning, the smoother's online ATE <= the EKF's + 2 cm;
  - refine: the smoother's refined ATE <= its final + 1 cm.
Runs `rosam bench`'s task layer on a process pool (or reads a bench.csv it wrote), prints one
row per case with the rule it breaks, and the count of breaks.

    .venv/bin/python scripts/do_no_harm.py [--seeds 3] [--workers 2] [--sources sim:room,sim:survey]
    .venv/bin/python scripts/do_no_harm.py --csv results/bench/bench.csv
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict

HARM_REL, HARM_ABS, BEHIND_ABS, REFINE_ABS = 1.05, 0.02, 0.02, 0.01
NO_TRUTH_M = 1e-6  # dead reckoning this close to the truth: the truth is the odometry
ESTIMATORS = ["rosam", "ekf", "deadreckoning"]


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def measure(sources: list[str] | None, seeds: int, workers: int | None) -> list[dict]:
    from rosam.bench.pool import Pool
    from rosam.bench.run import run_tasks
    from rosam.bench.suites import Suite, expand, load_suite
    from rosam.config import load_config

    suite = load_suite("standard")
    if sources:
        suite = Suite("do_no_harm", sources, seeds)
    tasks = expand(suite, ESTIMATORS, load_config(None), seeds=seeds)
    with Pool("processes", workers) as pool:
        rows = run_tasks(tasks, pool, progress=True).rows
    out = []
    for r in rows:
        m = r.get("metrics") or {}
        out.append({"source": r["source"], "seed": r.get("seed"), "estimator": r["estimator"],
                    "error": r.get("error"), **{k: m.get(k) for k in ("ate_online_m", "ate_final_m", "ate_refined_m")}})
    return out


def read_csv(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def breaks(figs: dict[str, dict]) -> list[str]:
    """The rules one case breaks, given {estimator: {metric: value}}."""
    dr = _num(figs.get("deadreckoning", {}).get("ate_online_m"))
    out = []
    if dr <= NO_TRUTH_M:
        # the source's truth is its own odometry chained (the wheel's GOATS files): ATE then
        # measures only the distance from dead reckoning, which ranges must add; not judged
        return ["not judged: the truth is the dead-reckoned odometry"]
    if math.isfinite(dr):
        limit = HARM_REL * dr + HARM_ABS
        for est in ("rosam", "ekf"):
            for metric in ("ate_online_m", "ate_final_m"):
                v = _num(figs.get(est, {}).get(metric))
                if v > limit:
                    out.append(f"{est} {metric.split('_')[1]} {v:.3f} > {limit:.3f} (DR)")
    ekf, ros = _num(figs.get("ekf", {}).get("ate_online_m")), _num(figs.get("rosam", {}).get("ate_online_m"))
    if ekf < dr and ros > ekf + BEHIND_ABS:
        out.append(f"rosam online {ros:.3f} > {ekf + BEHIND_ABS:.3f} (EKF)")
    fin, ref = _num(figs.get("rosam", {}).get("ate_final_m")), _num(figs.get("rosam", {}).get("ate_refined_m"))
    if ref > fin + REFINE_ABS:
        out.append(f"rosam refined {ref:.3f} > {fin + REFINE_ABS:.3f} (final)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", help="read a bench.csv instead of running")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--sources", help="comma-separated specs instead of the standard suite")
    args = ap.parse_args(argv)
    rows = read_csv(args.csv) if args.csv else measure(
        args.sources.split(",") if args.sources else None, args.seeds, args.workers)
    cases: dict[tuple, dict] = defaultdict(dict)
    for r in rows:
        if r.get("error"):
            print(f"error: {r['source']} seed {r.get('seed')} {r['estimator']}: {r['error']}", file=sys.stderr)
        cases[(r["source"], str(r.get("seed") or ""))][r["estimator"]] = r
    n_broken = not_judged = 0
    print(f"{'source':32s} {'seed':>4s} {'DR':>8s} {'ekf on':>8s} {'rosam on':>9s} {'final':>8s} {'refined':>8s}  breaks")
    for (src, seed), figs in cases.items():
        why = breaks(figs)
        skipped = bool(why) and why[0].startswith("not judged")
        not_judged += skipped
        n_broken += bool(why) and not skipped
        g = lambda e, m: _num(figs.get(e, {}).get(m))  # noqa: E731
        print(f"{src[:32]:32s} {seed:>4s} {g('deadreckoning', 'ate_online_m'):8.3f} {g('ekf', 'ate_online_m'):8.3f} "
              f"{g('rosam', 'ate_online_m'):9.3f} {g('rosam', 'ate_final_m'):8.3f} {g('rosam', 'ate_refined_m'):8.3f}  "
              + "; ".join(why))
    print(f"{n_broken} of {len(cases) - not_judged} judged cases break a rule ({not_judged} not judged)")
    return 1 if n_broken else 0


if __name__ == "__main__":
    sys.exit(main())
