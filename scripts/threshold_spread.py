#!/usr/bin/env python
"""How far the regression figures move between runs and between platform-like environments,
to set each threshold's margin from what determinism allows (issue 25).

Each variant measures every regression case (scripts/update_thresholds.py's measurement) in a
fresh process with its own environment and stores the figures at full precision:

    base      the defaults (BLAS single-threaded in the pool's workers)
    again     the same again: must be bit-identical on one machine
    threads2  OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=2: another reduction order in the BLAS
    oldcpu    OPENBLAS_CORETYPE=Nehalem and NPY_DISABLE_CPU_FEATURES=X86_V3: the BLAS kernels
              and numpy's SIMD loops (sin, cos, hypot, ...) of an x86-64-v2 machine, which
              differ from this machine's AVX2/FMA ones in the last bits: a stand-in for
              another platform (the pinned sim streams moved this way with numpy 2.4.6)

gtsam's wheel has no TBB and no OpenMP, so it has no thread count to vary. Then, per
(case, estimator, metric), the largest move from ``base`` over the variants, in metres and
relative, and how many entries fit a candidate margin.

    python scripts/threshold_spread.py [--variants base,again,threads2,oldcpu] [--out DIR]
                                       [--cases plaza2,...] [--margin 0.02,0.005]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "regression"))

VARIANTS = {
    "base": {},
    "again": {},
    "threads2": {"OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"},
    "oldcpu": {"OPENBLAS_CORETYPE": "Nehalem", "NPY_DISABLE_CPU_FEATURES": "X86_V3"},
}


def measure_here(cases: list[str], out: Path) -> None:
    """One variant, in this process: every case and estimator, figures at full precision."""
    import regression
    from rosam.pipeline import available_estimators

    names, _ = available_estimators(regression.ESTIMATORS)
    regression.measure_many(cases, tuple(names), say=lambda line: print(line, file=sys.stderr, flush=True))
    figures = {c: regression.measure(c, tuple(names)) for c in cases}
    out.write_text(json.dumps(figures, indent=1, sort_keys=True))


def spread(runs: dict[str, dict]) -> list[tuple[str, str, str, float, float, float, str]]:
    """(case, estimator, metric, base value, largest |move| in m, relative, the variant that
    moved it most) per entry."""
    base = runs["base"]
    rows = []
    for case, ests in base.items():
        for est, metrics in ests.items():
            for metric, v in metrics.items():
                moves = {name: abs(r[case][est][metric] - v) if metric in r.get(case, {}).get(est, {})
                         else float("inf") for name, r in runs.items() if name != "base"}
                worst = max(moves, key=moves.__getitem__, default="-")
                d = moves.get(worst, 0.0)
                rows.append((case, est, metric, v, d, d / v if v else (0.0 if d == 0 else float("inf")),
                             worst if d > 0 else "-"))
    return rows


def main(argv=None) -> int:
    import regression

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--cases", help="comma-separated subset of the regression cases (default: all)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "threshold_spread")
    ap.add_argument("--margin", default="0.02,0.005", help="rel,abs_m to count entries against")
    ap.add_argument("--_one", help=argparse.SUPPRESS)  # internal: measure one variant here
    args = ap.parse_args(argv)
    cases = regression.CASES if not args.cases else [c.strip() for c in args.cases.split(",") if c.strip()]
    if args._one:
        measure_here(cases, Path(args._one))
        return 0
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or "base" not in variants:
        ap.error(f"variants are {', '.join(VARIANTS)} and must include base (got {args.variants})")
    args.out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name in variants:
        path = args.out / f"{name}.json"
        if not path.exists():  # a variant measured before is reused: delete its file to redo it
            t0 = time.monotonic()
            env = dict(os.environ, **VARIANTS[name], PYTHONPATH=str(ROOT))
            cmd = [sys.executable, __file__, "--_one", str(path)] + (["--cases", args.cases] if args.cases else [])
            rc = subprocess.call(cmd, env=env)
            if rc != 0:
                print(f"variant {name}: measuring failed (exit {rc})", file=sys.stderr)
                return 1
            print(f"variant {name}: measured in {time.monotonic() - t0:.0f} s", file=sys.stderr)
        runs[name] = json.loads(path.read_text())
    rel, abs_m = (float(x) for x in args.margin.split(","))
    rows = spread(runs)
    print(f"{'case':44} {'estimator':13} {'metric':14} {'value':>9} {'move m':>10} {'move rel':>9}  by")
    for case, est, metric, v, d, r, worst in sorted(rows, key=lambda row: -row[4]):
        if d > 0:
            print(f"{case[:44]:44} {est:13} {metric:14} {v:9.4f} {d:10.2e} {r:9.2e}  {worst}")
    identical = sum(row[4] == 0 for row in rows)
    fits = sum(d <= v * rel / 2 + abs_m / 2 for _, _, _, v, d, _, _ in rows)
    print(f"{len(rows)} entries over {', '.join(variants)}: {identical} identical in every variant; "
          f"{fits} move by at most half of {rel:g} rel + {abs_m:g} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
