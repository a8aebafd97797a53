#!/usr/bin/env python
"""Re-measure the regression figures and rewrite tests/regression/thresholds.toml.

Prints a diff of every (source, estimator, metric): old and new measured value and
threshold. Without --write nothing is written. A threshold that would get looser is written
only with --allow-looser, so loosening one is always a visible, reviewed change. Margins
(rel, abs_m, and the why of a wider one) already in the file are kept; new entries get the
default margin (2 % + 5 mm, see tests/regression/regression.py); ``--margin REL,ABS_M`` sets
that margin on every entry measured, except those that state why they need their own.
Estimators that cannot be imported keep their old entries.

    .venv/bin/python scripts/update_thresholds.py [--cases plaza2,sim:nlos?seed=0] [--margin 0.02,0.005]
                                                  [--write] [--allow-looser]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "regression"))

import regression  # noqa: E402
from rosam.report import available_estimators  # noqa: E402


def margin_of(before: dict | None, reset: dict | None) -> dict:
    """The margin an entry keeps: its own when it states why, else ``reset`` when given, else
    its own, else the default."""
    if before is not None and (before.get("why") or reset is None):
        return {k: before[k] for k in ("rel", "abs_m", "why") if k in before}
    return dict(reset or regression.DEFAULT_MARGIN)


def remeasure(cases: list[str], names: list[str], old: dict, margin: dict | None = None) -> dict:
    """Every case measured at once on the process pool (one task per case and estimator)."""
    new = {c: {e: dict(m) for e, m in ests.items()} for c, ests in old.items()}
    regression.measure_many(cases, tuple(names), say=lambda line: print(line, file=sys.stderr, flush=True))
    for case in cases:
        figures = regression.measure(case, tuple(names))
        for est, values in figures.items():
            before = old.get(case, {}).get(est, {})
            new.setdefault(case, {})[est] = {
                metric: {"measured": round(v, 4), **margin_of(before.get(metric), margin)}
                for metric, v in values.items()
            }
    return new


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
    p.add_argument("--margin", help="REL,ABS_M: the margin of every entry measured (e.g. 0.02,0.005), "
                                    "but those that state why they need their own")
    args = p.parse_args(argv)
    margin = None
    if args.margin:
        try:
            rel, abs_m = (float(x) for x in args.margin.split(","))
        except ValueError:
            p.error(f"--margin REL,ABS_M, e.g. 0.02,0.005 (got {args.margin!r})")
        if not (0 <= rel < 1 and 0 <= abs_m < 1):
            p.error(f"--margin {args.margin}: REL and ABS_M must be in [0, 1)")
        margin = {"rel": rel, "abs_m": abs_m}
    cases = regression.CASES if not args.cases else [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in regression.CASES]
    if unknown:
        p.error(f"unknown case {unknown[0]!r}; cases are {', '.join(regression.CASES)}")
    names, missing = available_estimators(regression.ESTIMATORS)
    for name, why in missing.items():
        print(f"skipping estimator {name}: {why} (its old entries are kept)", file=sys.stderr)
    old = regression.load()
    t0 = time.perf_counter()
    new = remeasure(cases, names, old, margin)
    lines, looser = diff(old, new)
    print(f"{len(lines)} change(s) to {regression.THRESHOLDS} (measuring took {time.perf_counter() - t0:.0f} s):")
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
