#!/usr/bin/env python
"""Speed where users feel it (issue 26): every case of the issue's table in one run, each
figure beside its target, as ratios where a peer exists.

    .venv/bin/python scripts/bench_speed.py [--quick] [--repeat 3] [--json FILE]

Cases (``--quick``: the same measurements on a few seconds of data each, to check the script
works; its figures mean nothing):

- start-up, 16 anchors (`sim:default?n_anchors=16&layout=random&duration_s=20`): rosam's
  slowest single `process()` call and its realtime factor;
- 64 known anchors, 80 ranges/s in all, 120 s: realtime factor of rosam and the EKF, rosam's
  per-event p99;
- range-only smoother (`sim:dwm1001`, `sim:noodom`, `sim:rangeonly`): realtime factor and
  the refine's time over the online pass's;
- live DWM1001 stand-in (`sim:dwm1001` written by the virtual device, read by `rosam live`'s
  loop with both estimators, started as a user would): line-to-pose median and p99 per
  estimator, rosam p99 / EKF p99; and the 16-anchor start-up through `rosam live` (csv lines,
  the start pose given, the map to be found, as `rosam run` has it): the EKF's p99 beside
  rosam against the EKF alone, whether rosam's start-up batch holds up the other estimator;
- `rosam run plaza1` whole (rosam's online pass + refine) against GTSAM's RangeISAMExample
  ported to Python (scripts/range_isam_example.py) on the same events, interleaved,
  ``--repeat`` times: the ratio of medians;
- the EKF's `estimate()` against its `process()` with 64 known anchors, through the runner.

The task rows go through `rosam bench`'s task layer (rosam.bench.task.run_task: the figures
of `rosam run`'s metrics.json), one task at a time in this process, so that no two cases
share the cores. The live rows use the virtual-device harness of bench_live_latency.py.
Prints a table of figure against target and writes the figures as JSON (``--json``).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other bench scripts beside it
from rosam.cli import single_threaded_numerics  # noqa: E402

single_threaded_numerics()  # as the `rosam` command runs, before numpy is imported

import numpy as np  # noqa: E402

STARTUP16 = "sim:default?n_anchors=16&layout=random&duration_s=20"
KNOWN64 = "sim?n_anchors=64&layout=random&field_size=20&duration_s=120&range_rate=1.25&known_anchors=true"
RANGE_ONLY = ["sim:dwm1001", "sim:noodom", "sim:rangeonly"]
LIVE = "sim:dwm1001"
PLAZA = "plaza1"


def shorter(spec: str, seconds: float) -> str:
    """``spec`` cut to ``seconds`` of data (the quick mode)."""
    import re

    if "duration_s=" in spec:
        return re.sub(r"duration_s=[0-9.]+", f"duration_s={seconds:g}", spec)
    return f"{spec}{'&' if '?' in spec else '?'}duration_s={seconds:g}"


def load() -> str:
    """The load averages (1, 5, 15 min) and the core count, as the figures' context."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} on {os.cpu_count()} cores"


# ------------------------------------------------------------------ measurements

def task_metrics(spec: str, estimator: str, config) -> dict:
    """One `rosam bench` task run here: the estimator's metrics.json entry."""
    from rosam.bench.task import Task, run_task

    res = run_task(Task(spec, estimator, config))
    if res["error"]:
        raise RuntimeError(f"{estimator} on {spec}: {res['error']}")
    return res["metrics"]


def estimate_cost(spec: str, config) -> dict:
    """The EKF through the runner, each `process()` and each `estimate()` the runner asks for
    timed on its own (ms)."""
    from rosam.core.source import EstimatorContext
    from rosam.estimators import make_estimator
    from rosam.runner import run_estimators
    from rosam.sources import open_source

    src = open_source(spec, config)
    ekf = make_estimator("ekf", config, EstimatorContext.from_meta(src.meta))
    times: dict[str, list[float]] = {"process": [], "estimate": []}

    def timed(name, fn):
        def call(*a):
            t0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                times[name].append(time.perf_counter() - t0)
        return call

    ekf.process, ekf.estimate = timed("process", ekf.process), timed("estimate", ekf.estimate)
    run_estimators(src, {"ekf": ekf}, limits=config.input)
    p, e = (np.asarray(times[k]) * 1e3 for k in ("process", "estimate"))
    return {"process_median_ms": float(np.median(p)), "estimate_median_ms": float(np.median(e)),
            "process_total_s": float(p.sum() / 1e3), "estimate_total_s": float(e.sum() / 1e3),
            "estimates": int(len(e)), "events": int(len(p))}


def versus_example(spec: str, config, repeat: int) -> dict:
    """rosam's online pass + refine against the GTSAM example port, interleaved (s)."""
    from range_isam_example import run_example
    from rosam.sources import open_source

    ours, theirs = [], []
    for _ in range(repeat):
        m = task_metrics(spec, "rosam", config)
        ours.append(m["wall_s"] + (m["refine_s"] or 0.0))
        theirs.append(run_example(open_source(spec, config))[0])
    return {"rosam_s": ours, "example_s": theirs, "ratio": statistics.median(ours) / statistics.median(theirs)}


def live(spec: str, names: list[str], fmt: str, config, as_user: bool, tail_s: float) -> dict:
    """Line-to-pose latency per estimator, and the lines the device wrote."""
    from bench_live_latency import latency_ms, on_device

    # as_user: a DWM1001 kit (anchors in its lines, no start pose); else the start pose given
    # and the map to be found, as `rosam run` of the same sim has it
    bank, dev = on_device(spec, names, fmt, config, as_user=as_user, odometry=not as_user, anchors_file=False,
                          tail_s=tail_s)
    return {**latency_ms(bank), "lines": dev.lines}


# ------------------------------------------------------------------ the table

def row(case: str, figure: str, value, target: str, met: bool | None, **detail) -> dict:
    return {"case": case, "figure": figure, "value": value, "target": target, "met": met, "detail": detail}


def at_least(v, x):
    return None if v is None else bool(v >= x)


def at_most(v, x):
    return None if v is None else bool(v <= x)


def measure(quick: bool, repeat: int, say=print) -> list[dict]:
    from rosam.config import load_config

    config = load_config()
    cut = (lambda s, n=3.0: shorter(s, n)) if quick else (lambda s, n=None: s)
    rows = []

    say("start-up, 16 anchors ...")
    spec = cut(STARTUP16)
    m = task_metrics(spec, "rosam", config)
    rows.append(row("start-up, 16 anchors", "rosam slowest process() (ms)", m["latency_ms"]["max"], "<= 500",
                    at_most(m["latency_ms"]["max"], 500.0), spec=spec))
    rows.append(row("start-up, 16 anchors", "rosam realtime x", m["realtime_factor"], ">= 20",
                    at_least(m["realtime_factor"], 20.0), spec=spec))

    say("64 known anchors ...")
    spec = cut(KNOWN64)
    for name in ("rosam", "ekf"):
        m = task_metrics(spec, name, config)
        rows.append(row("64 known anchors", f"{name} realtime x", m["realtime_factor"], ">= 50",
                        at_least(m["realtime_factor"], 50.0), spec=spec))
        rows.append(row("64 known anchors", f"{name} per-event p99 (ms)", m["latency_ms"]["p99"],
                        "<= 10" if name == "rosam" else "-",
                        at_most(m["latency_ms"]["p99"], 10.0) if name == "rosam" else None, spec=spec))

    for spec in RANGE_ONLY:
        spec = cut(spec)
        say(f"range-only {spec} ...")
        m = task_metrics(spec, "rosam", config)
        ratio = (m["refine_s"] or 0.0) / m["wall_s"] if m["wall_s"] else None
        rows.append(row(f"range-only {spec}", "rosam realtime x", m["realtime_factor"], ">= 100",
                        at_least(m["realtime_factor"], 100.0), spec=spec))
        rows.append(row(f"range-only {spec}", "rosam refine / online", ratio, "<= 0.3", at_most(ratio, 0.3),
                        spec=spec, refine_s=m["refine_s"], online_s=m["wall_s"]))

    spec = cut(LIVE, 3.0)
    say(f"live {spec} (real time) ...")
    tail = 1.0 if quick else 5.0
    lat = live(spec, ["rosam", "ekf"], "dwm1001", config, as_user=True, tail_s=tail)
    for name in ("rosam", "ekf"):
        rows.append(row("live DWM1001 stand-in", f"{name} line-to-pose median (ms)", lat[name]["median"], "-", None,
                        spec=spec, poses=lat[name]["poses"], lines=lat["lines"]))
        rows.append(row("live DWM1001 stand-in", f"{name} line-to-pose p99 (ms)", lat[name]["p99"], "-", None,
                        spec=spec, max_ms=lat[name]["max"]))
    ratio = lat["rosam"]["p99"] / lat["ekf"]["p99"] if lat["rosam"]["p99"] and lat["ekf"]["p99"] else None
    rows.append(row("live DWM1001 stand-in", "rosam p99 / ekf p99", ratio, "<= 2", at_most(ratio, 2.0), spec=spec))

    spec = cut(STARTUP16, 3.0)
    say(f"live {spec}, the EKF beside rosam and alone (real time) ...")
    both = live(spec, ["rosam", "ekf"], "csv", config, as_user=False, tail_s=tail)
    alone = live(spec, ["ekf"], "csv", config, as_user=False, tail_s=tail)
    ratio = both["ekf"]["p99"] / alone["ekf"]["p99"] if both["ekf"]["p99"] and alone["ekf"]["p99"] else None
    rows.append(row("live 16-anchor start-up", "ekf p99 beside rosam / alone", ratio, "<= 2", at_most(ratio, 2.0),
                    spec=spec, beside_ms=both["ekf"]["p99"], alone_ms=alone["ekf"]["p99"],
                    rosam_p99_ms=both["rosam"]["p99"], rosam_max_ms=both["rosam"]["max"], lines=both["lines"],
                    poses_beside=both["ekf"]["poses"], poses_alone=alone["ekf"]["poses"]))

    spec = "sim:default?duration_s=5" if quick else PLAZA
    say(f"{spec}: rosam against the GTSAM example, interleaved x{repeat} ...")
    v = versus_example(spec, config, repeat)
    rows.append(row(f"{spec} whole vs GTSAM example", "rosam (online + refine) / example", v["ratio"], "<= 0.8",
                    at_most(v["ratio"], 0.8), spec=spec, rosam_s=v["rosam_s"], example_s=v["example_s"]))

    spec = cut(KNOWN64)
    say("EKF estimate() against process(), 64 known anchors ...")
    c = estimate_cost(spec, config)
    ratio = c["estimate_median_ms"] / c["process_median_ms"]
    rows.append(row("EKF estimate(), 64 anchors", "estimate() / process(), medians", ratio, "<= 1 (a copy)",
                    at_most(ratio, 1.0), spec=spec, **c))
    return rows


def fmt(v) -> str:
    if v is None:
        return "-"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def table(rows: list[dict]) -> str:
    lines = ["| case | figure | measured | target | met |", "|---|---|--:|---|---|"]
    for r in rows:
        met = "-" if r["met"] is None else ("yes" if r["met"] else "**no**")
        lines.append(f"| {r['case']} | {r['figure']} | {fmt(r['value'])} | {r['target']} | {met} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a few seconds of data per case: checks the script, not the speed")
    ap.add_argument("--repeat", type=int, default=None, help="interleaved runs of the plaza1 comparison (default 3; quick 1)")
    ap.add_argument("--json", metavar="FILE", help="write the figures here")
    args = ap.parse_args(argv)
    repeat = args.repeat or (1 if args.quick else 3)
    before = load()
    t0 = time.perf_counter()
    rows = measure(args.quick, repeat, say=lambda m: print(m, file=sys.stderr, flush=True))
    after = load()
    out = {"quick": args.quick, "repeat": repeat, "load_before": before, "load_after": after,
           "wall_s": time.perf_counter() - t0, "rows": rows}
    print(f"{before} before, {after} after; {out['wall_s']:.0f} s")
    print(table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
