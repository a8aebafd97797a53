#!/usr/bin/env python
"""Re-measure the regression figures and rewrite tests/regression/thresholds.toml.

Prints a diff of every (source, estimator, metric): old and new measured value and
threshold. Without --write nothing is written. A threshold that would get looser is written
only with --allow-looser, so loosening one is always a visible, reviewed change. Margins
(rel, abs_m) already in the file are kept; new entries get the default margin. Estimators
that cannot be imported keep their old entries.

    .venv/bin/python scripts/update_thresholds.py [--cases plaza2,sim:nlos?seed=0] [--write] [--allow-looser]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "regression"))

import regression  # noqa: E402
from rosam.report import available_estimators  # noqa: E402


def remeasure(cases: list[str], names: list[str], old: dict) -> tuple[dict, dict[str, float]]:
    new = {c: {e: dict(m) for e, m in ests.items()} for c, ests in old.items()}
    seconds = {}
    for case in cases:
        t0 = time.perf_counter()
        figures = regression.measure(case, tuple(names))
        seconds[case] = time.perf_counter() - t0
        print(f"measured {case} in {seconds[case]:.1f} s", file=sys.stderr)
        for est, values in figures.items():
            before = old.get(case, {}).get(est, {})
            new.setdefault(case, {})[est] = {
                metric: {"measured": round(v, 4), **{k: before.get(metric, regression.DEFAULT_MARGIN)[k]
                                                     for k in ("rel", "abs_m")}}
                for metric, v in values.items()
            }
    return new, seconds


def diff(old: dict, new: dict) -> tuple[list[str], int]:
    lines, looser = [], 0
    for case in sorted(set(old) | set(new)):
        for est in sorted(set(old.get(case, {})) | set(new.get(case, {}))):
            o, n = old.get(case, {}).get(est, {}), new.get(case, {}).get(est, {})
            for metric in regression.METRICS:
                a, b = o.get(metric), n.get(metric)
                if a is None and b is None:
                    continue
                if b is None:
                    lines.append(f"  removed  {case:24} {est:14} {metric:15} was {a['measured']:.4f}")
                    continue
                tb = regression.threshold(b)
                if a is None:
                    lines.append(f"  new      {case:24} {est:14} {metric:15} measured {b['measured']:.4f} "
                                 f"threshold {tb:.4f}")
                    continue
                ta = regression.threshold(a)
                if abs(tb - ta) < 5e-5:
                    continue
                tag = "LOOSER" if tb > ta else "tighter"
                looser += tb > ta
                lines.append(f"  {tag:8} {case:24} {est:14} {metric:15} measured {a['measured']:.4f} -> "
                             f"{b['measured']:.4f}, threshold {ta:.4f} -> {tb:.4f}")
    return lines, looser


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", help="comma-separated subset of: " + ", ".join(regression.CASES))
    p.add_argument("--write", action="store_true", help="rewrite thresholds.toml")
    p.add_argument("--allow-looser", action="store_true", help="also write thresholds that get looser")
    args = p.parse_args(argv)
    cases = regression.CASES if not args.cases else [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in regression.CASES]
    if unknown:
        p.error(f"unknown case {unknown[0]!r}; cases are {', '.join(regression.CASES)}")
    names, missing = available_estimators(regression.ESTIMATORS)
    for name, why in missing.items():
        print(f"skipping estimator {name}: {why} (its old entries are kept)", file=sys.stderr)
    old = regression.load()
    new, seconds = remeasure(cases, names, old)
    lines, looser = diff(old, new)
    print(f"{len(lines)} change(s) to {regression.THRESHOLDS} (measuring took {sum(seconds.values()):.0f} s):")
    print("\n".join(lines) if lines else "  none")
    if not args.write:
        print("dry run: nothing written (--write to rewrite the file)")
        return 0
    if looser and not args.allow_looser:
        print(f"refusing to write: {looser} threshold(s) would get looser; check why, then rerun with "
              f"--write --allow-looser", file=sys.stderr)
        return 1
    regression.THRESHOLDS.write_text(regression.dumps(new))
    print(f"wrote {regression.THRESHOLDS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
