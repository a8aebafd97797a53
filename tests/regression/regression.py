"""The regression suite's one definition: which sources, which metrics, how a threshold is
computed from the measured value and its stated margin, and how thresholds.toml is read and
written. Used by test_regression.py and by scripts/update_thresholds.py alike."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

THRESHOLDS = Path(__file__).with_name("thresholds.toml")

# Real logs, then seeded sim scenarios (seed pinned in the spec so a change of the default
# seed cannot move the figures silently).
CASES = ["plaza1", "plaza2", "sim:default?seed=0", "sim:nlos?seed=0", "sim:dropouts?seed=0",
         "sim:bias?seed=0", "sim:noodom?seed=0",
         # Found by the robustness sweep (scripts/sweep.py): a long straight first leg far from
         # the anchors in an 80 m field, a large range bias, and heavy one-sided NLOS.
         "sim:loop?seed=2&field_size=80&speed=1.5&duration_s=300",
         "sim:loop?seed=1&range_scale=1.07&range_offset=0.5",
         "sim:random?seed=1&nlos_rate=0.2&nlos_max=10",
         # Beyond Plaza (issue 10): the PyFG logs the gtsam wheel ships (their ground truth is
         # the chained odometry, so dead reckoning scores 0 and the figure to keep low is how
         # much harm the ranges do), lateral slip, one anchor, sparse ranges to surveyed
         # anchors, and range-only tracking at 1 m/s with known anchors.
         "pyfg:goats_15", "pyfg:goats_16", "sim:slip?seed=0", "sim:oneanchor?seed=0",
         "sim:sparse?seed=0", "sim:rangeonly?seed=0",
         # The issue-10 live case's stand-in: a DWM1001 kit in a 12 x 9 m room, a tag walked at
         # 0.8 m/s on a figure-eight, ranges only, anchors known (sim:dwm1001).
         "sim:dwm1001?seed=0",
         # The held-out kinds of data (issue 22): a 2.4 m room with ranges stating twice their
         # noise and no start pose, a kilometre acoustic field with heavy tails stating a fifth
         # of theirs, a survey of beacons ranged about once with priors, near-perfect odometry
         # with one anchor, and a pessimistic statement.
         "sim:room?seed=0", "sim:acoustic?seed=0", "sim:survey?seed=0", "sim:precise?seed=0",
         "sim:pessimistic?seed=0",
         # Several robots (issue 23): three robots with ranges between them, robot A's start
         # the only one stated (the smoother's joint window; the top-level figures score all
         # robots under one alignment), and four tags tracked against known anchors.
         "sim:multirobot?seed=0", "sim:tags?seed=0&duration_s=30"]
ESTIMATORS = ["rosam", "ekf", "deadreckoning"]
METRICS = ["ate_online_m", "ate_final_m", "ate_refined_m", "anchor_rmse_m", "anchor_max_m"]

# Margins given to an entry when it is first measured (or by update_thresholds.py --margin);
# every entry then states its own. Both estimators are deterministic on a seeded stream and
# refine's budget is work, not wall time, so the margin only absorbs numeric differences
# between platforms, not noise. Measured with scripts/threshold_spread.py (every case, 239
# figures): a rerun and 2 BLAS threads are bit-identical; the BLAS kernels and numpy SIMD
# loops of an x86-64-v2 machine move a figure by at most 0.11 mm (sim:room's anchors, 1.1 %),
# all others by under 1.3 um. 2 % + 5 mm is more than 40 times that; an entry that varies
# more states a wider margin and its ``why``.
DEFAULT_MARGIN = {"rel": 0.02, "abs_m": 0.005}


def threshold(entry: dict) -> float:
    """threshold = measured * (1 + rel) + abs_m."""
    return entry["measured"] * (1.0 + entry["rel"]) + entry["abs_m"]


def margin_text(entry: dict) -> str:
    """'+2 % +5 mm', as the file's comments and the test's failures show it."""
    return f"+{entry['rel'] * 100:g} % +{entry['abs_m'] * 1000:g} mm"


def scored(metrics_entry: dict) -> dict[str, float]:
    """The figures the suite checks for one estimator, from its metrics.json entry
    (missing or NaN figures are left out)."""
    m = dict(metrics_entry)
    errs = m.get("anchor_error_m") or {}
    m["anchor_max_m"] = max(errs.values()) if errs else None
    return {k: float(m[k]) for k in METRICS if m.get(k) is not None and math.isfinite(m[k])}


# How many cases run at once: the bench's task layer (one task per case and estimator) on a
# local process pool; ROSAM_TEST_WORKERS=1 runs one task at a time.
WORKERS = int(os.environ.get("ROSAM_TEST_WORKERS", "0")) or None
_MEASURED: dict[tuple[str, tuple[str, ...]], dict[str, dict[str, float]] | Exception] = {}


def measure_many(specs: list[str], names: tuple[str, ...], workers: int | None = WORKERS, say=None) -> None:
    """Run every (case, estimator) not yet measured as one task of rosam.bench on a process
    pool; the figures are kept for ``measure``, which raises for a case whose task failed.
    ``say(line)``: one line per task done (minutes of measuring must not look like a hang)."""
    from rosam.bench.pool import Pool
    from rosam.bench.run import run_tasks
    from rosam.bench.task import Task
    from rosam.config import load_config

    todo = [s for s in dict.fromkeys(specs) if (s, names) not in _MEASURED]
    if not todo:
        return
    config = load_config(None)
    tasks = [Task(spec, name, config) for spec in todo for name in names]
    t0 = time.monotonic()

    def done(row, n, total):
        if say is not None:
            say(f"regression: {n}/{total} measured ({row['estimator']} on {row['source']}"
                f"{', failed' if row['error'] else ''}; {time.monotonic() - t0:.0f} s so far)")

    if say is not None:
        say(f"regression: measuring {len(tasks)} (case, estimator) tasks before the first check")
    with Pool("processes", workers) as pool:
        rows = run_tasks(tasks, pool, on_row=done).rows
    for spec in todo:
        mine = [r for r in rows if r["source"] == spec]
        errors = [f"{r['estimator']} on {spec}: {r['error']}" for r in mine if r["error"]]
        _MEASURED[(spec, names)] = ({r["estimator"]: scored(r["metrics"]) for r in mine} if not errors
                                    else RuntimeError("; ".join(errors)))


def measure(spec: str, names: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Every estimator in ``names`` on ``spec`` (each its own task on the same events: the
    stream is deterministic), measured once per session however many tests read it."""
    measure_many([spec], names)
    figures = _MEASURED[(spec, names)]
    if isinstance(figures, Exception):
        raise figures
    return figures


def load(path: Path = THRESHOLDS) -> dict:
    """{case: {estimator: {metric: {"measured", "rel", "abs_m"}}}}; empty when missing."""
    import tomllib

    if not path.exists():
        return {}
    return tomllib.loads(path.read_text()).get("cases", {})


HEADER = """\
# Regression thresholds: for every (source, estimator, metric) the value measured on the
# reference run and the margin allowed above it, its own on every line:
#
#     threshold = measured * (1 + rel) + abs_m        (metres)
#
# The margin is 2 % + 5 mm unless a line says otherwise and why (``why = "..."``). It is what
# determinism allows across platforms: the figures are deterministic (refine's budget is work,
# not wall time); scripts/threshold_spread.py measured every case twice, with 2 BLAS threads,
# and with an x86-64-v2 machine's BLAS kernels and numpy SIMD loops: the first two are
# bit-identical, the third moves a figure by 0.11 mm at most (sim:room's anchors), under
# 1.3 um everywhere else. The margin is not for noise: a figure that moves is a change.
#
# tests/regression/test_regression.py fails when a figure exceeds its threshold, or when an
# importable estimator has no entry. Regenerate the measured values with
#     .venv/bin/python scripts/update_thresholds.py           (prints the diff only)
#     .venv/bin/python scripts/update_thresholds.py --write   (rewrites this file)
# A looser threshold is written only with --allow-looser: changing one is a reviewed change.
"""


def _key(s: str) -> str:
    return s if s.replace("_", "").replace("-", "").isalnum() else '"' + s.replace('"', '\\"') + '"'


def dumps(cases: dict) -> str:
    lines = [HEADER]
    for case in [c for c in CASES if c in cases] + sorted(set(cases) - set(CASES)):
        for est in [e for e in ESTIMATORS if e in cases[case]] + sorted(set(cases[case]) - set(ESTIMATORS)):
            lines.append(f"[cases.{_key(case)}.{_key(est)}]")
            for metric in [m for m in METRICS if m in cases[case][est]]:
                e = cases[case][est][metric]
                why = f", why = {json.dumps(e['why'])}" if e.get("why") else ""
                lines.append(f"{metric} = {{ measured = {e['measured']:.4f}, rel = {e['rel']:g}, "
                             f"abs_m = {e['abs_m']:g}{why} }}  # threshold {threshold(e):.4f} ({margin_text(e)})")
            lines.append("")
    return "\n".join(lines)
