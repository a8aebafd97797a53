#!/usr/bin/env python
"""Benchmark of the rosam smoother (figures for the README; not a test).

  bench_smoother.py hot        Plaza1 (or --source) without refine, in one run: rosam's
                               process() time (gtsam's update, the marginals, the rest), the
                               same factor stream replayed on a bare
                               IncrementalFixedLagSmoother (the gtsam-alone floor; also with
                               the newest pose read after each update; and rosam's own
                               stream, Python range factors and all), a minimal Python
                               driver on the same events (what Python itself costs), rosam's
                               parts that run a few hundred times in all (marginals, start-up
                               batch, anchor fits, scale re-fits, rebuilds), a port of
                               GTSAM's RangeISAMExample (range_isam_example.py), the ratios,
                               per-update p99, the slowest process() call (medians of
                               --repeat runs); and `rosam run plaza2` whole process against
                               its estimator time (median of 5)
  bench_smoother.py plaza      Plaza1 (or --source): sliding window vs full iSAM2 (no
                               marginalisation) vs one batch LM: ATE and time, update p50/p99
  bench_smoother.py long       sim:long (10x Plaza1): p99 of the first vs last tenth of
                               updates, resident memory over the run
  bench_smoother.py nlos       20 seeds of sim:nlos: ATE spread and anchor errors
  bench_smoother.py factor     cost of the calibrated range CustomFactor vs gtsam's native one

Accuracy and speed are measured through the same runner and metrics as `rosam run`.
"""
from __future__ import annotations

import argparse
import math
import time

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # range_isam_example beside it

from rosam.config import Config, merge
from rosam.core.events import OdometryEvent
from rosam.core.source import EstimatorContext
from rosam.metrics import ate, run_metrics
from rosam.runner import run_estimators
from rosam.smoother.smoother import Smoother
from rosam.smoother.window import fixed_lag_smoother
from rosam.sources import open_source


def rss_mb() -> float:
    """Resident set size (VmRSS) of this process, MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def run(spec: str, refine: bool, keep_ranges: bool = True, overrides: dict | None = None):
    """One run through the runner; returns the per-update latencies (s) and (t, RSS MB)
    samples every 2000 events."""
    cfg = Config()
    src = open_source(spec, cfg)
    sm = Smoother(merge(cfg.rosam, overrides or {}), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    upd, upd_t, rss, upd_cpu = [], [], [], []
    last = {"u": 0, "n": 0}
    # This thread's CPU time per update as well: on a shared machine the wall-clock p99 is
    # mostly other processes' preemption, the CPU time is the smoother's own cost.
    process = sm.process

    def timed(ev):
        c0 = time.thread_time()
        process(ev)
        if sm.stats.extra["updates"] != last["u"]:
            upd_cpu.append(time.thread_time() - c0)

    sm.process = timed

    def on_event(ev, runs):
        r = runs["rosam"]
        u = sm.stats.extra["updates"]
        if u != last["u"]:
            upd.append(r.latencies_s[-1])
            upd_t.append(ev.t)
            last["u"] = u
        last["n"] += 1
        if last["n"] % 2000 == 0:
            # The outputs a run must keep grow with its length by design: the runner's online
            # poses (t, pose, 3x3 cov) and latencies, the smoother's final-trajectory track and
            # keyframes. Their bytes, so the rest (the smoother's state) can be seen apart.
            out = len(r.online) * 13 * 8 + len(r.latencies_s) * 8 + sm.track.nbytes()
            rss.append((ev.t, rss_mb(), out / 2 ** 20))

    res = run_estimators(src, {"rosam": sm}, refine=refine, on_event=on_event, keep_ranges=keep_ranges)
    sm.upd_cpu = np.array(upd_cpu)
    return src, sm, res, run_metrics(res)["estimators"]["rosam"], np.array(upd), np.array(rss).reshape(-1, 3)


def batch_from_dead_reckoning(sm):
    """The smoother's factors solved in one batch LM from dead-reckoned keyframes and the
    anchors' first multilateration, as a batch solver without the smoother would start. The
    smoother's own estimate is restored afterwards."""
    from rosam.core.se2 import compose
    from rosam.smoother.graph import adopt, full_graph, levenberg_marquardt

    tr, an = sm.track, sm.anchors
    saved = (tr.kf_pose.copy(), dict(an.xy), {k: v.copy() for k, v in an.calib.items()})
    try:
        tr.kf_pose[0] = tr.start
        for rec in sm.log.betweens:
            tr.kf_pose[rec.j] = compose(tr.kf_pose[rec.i], rec.rel)
        an.xy.update(an.first)
        for ck in an.calib:
            an.calib[ck] = np.array([1.0, 0.0])
        graph, values = full_graph(tr, sm.log, an, sm.ranges, sm.hold)
        adopt(levenberg_marquardt(graph, values, sm.cfg.refine.max_iterations), 0, len(tr), tr, an)
        return tr.final_trajectory()
    finally:
        tr.kf_pose, an.xy, an.calib = saved
        an.changed()


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q)) if len(x) else float("nan")


def bench_plaza(args):
    rows = []
    for label, over in (("sliding window (lag %g s)" % Config().rosam.window.lag_s, {}), ("full iSAM2 (no marginalisation)", {"window": {"full_isam2": True}})):
        src, sm, res, m, upd, _ = run(args.source, refine=label.startswith("sliding"), overrides=over)
        rows.append((label, m["ate_online_m"], m["ate_final_m"], m["wall_s"], m["realtime_factor"], pct(upd, 50), pct(upd, 99)))
        rows.append(("  per-update CPU time (this thread)", None, None, None, None, pct(sm.upd_cpu, 50), pct(sm.upd_cpu, 99)))
        if label.startswith("sliding"):
            rows.append(("  + refine (batch LM from the smoother)", None, m["ate_refined_m"], m["refine_s"], None, None, None))
            t0 = time.perf_counter()
            tr = batch_from_dead_reckoning(sm)
            bt = time.perf_counter() - t0
            rows.append(("one batch LM from dead reckoning", None, ate(tr, src.meta.ground_truth)[0], bt,
                         res.duration_s / bt, None, None))
    print(f"{args.source}: ATE (m) and time")
    print(f"{'estimator':42s} {'online':>7s} {'final':>7s} {'wall s':>8s} {'x real':>7s} {'p50 ms':>7s} {'p99 ms':>7s}")
    f = lambda v, w=7, d=3: f"{v:{w}.{d}f}" if v is not None and not (isinstance(v, float) and math.isnan(v)) else " " * (w - 1) + "-"
    for r in rows:
        print(f"{r[0]:42s} {f(r[1])} {f(r[2])} {f(r[3], 8, 2)} {f(r[4], 7, 0)} {f(r[5], 7, 2)} {f(r[6], 7, 2)}")


def bench_long(args):
    # As a live run would: no refine history, no copy of the ranges in the runner.
    src, sm, res, m, upd, rss = run(args.long_source, refine=False, keep_ranges=False, overrides={"refine": {"keep_history": False}})
    n = len(upd)
    first, last = upd[: n // 10], upd[-(n // 10):]
    print(f"{args.long_source}: {res.duration_s:.0f} s of data, {n} updates, wall {m['wall_s']:.1f} s, {m['realtime_factor']:.0f}x real time")
    print(f"update p99 first tenth {pct(first, 99):.2f} ms, last tenth {pct(last, 99):.2f} ms, ratio {pct(last, 99) / pct(first, 99):.2f}")
    print(f"update p50 first tenth {pct(first, 50):.2f} ms, last tenth {pct(last, 50):.2f} ms")
    cpu = sm.upd_cpu
    k = len(cpu) // 10
    if k:
        c_first, c_last = cpu[:k], cpu[-k:]
        print(f"update p99, CPU time of this thread: first tenth {pct(c_first, 99):.2f} ms, last tenth "
              f"{pct(c_last, 99):.2f} ms, ratio {pct(c_last, 99) / pct(c_first, 99):.2f}")
    if len(rss):
        # RSS (MB) in each tenth of the run's data time (mean of the samples in it)
        t = rss[:, 0] - res.first_t
        tenth = np.minimum((10 * t / max(res.duration_s, 1e-9)).astype(int), 9)
        for label, col in (("RSS", rss[:, 1]), ("RSS net of the recorded outputs", rss[:, 1] - rss[:, 2])):
            means = [float(np.mean(col[tenth == i])) if np.any(tenth == i) else float("nan") for i in range(10)]
            print(f"{label} per tenth (MB): " + " ".join(f"{v:.1f}" for v in means))
            print(f"  first tenth {means[0]:.1f} MB, second {means[1]:.1f} MB, last tenth {means[-1]:.1f} MB "
                  f"(last/second {means[-1] / means[1]:.3f}, last/first {means[-1] / means[0]:.3f})")
        print(f"recorded outputs at the end: {rss[-1, 2]:.1f} MB")
    print(f"ATE online {m['ate_online_m']:.3f} m, final {m['ate_final_m']:.3f} m")


def bench_nlos(args):
    ates, worst_anchor = [], []
    for seed in range(args.seeds):
        _, _, _, m, _, _ = run(f"sim:nlos?seed={seed}", refine=False)
        ates.append(m["ate_final_m"])
        worst_anchor.append(max(m["anchor_error_m"].values()) if m["anchor_error_m"] else float("inf"))
        print(f"seed {seed:2d}: ATE online {m['ate_online_m']:.3f} final {m['ate_final_m']:.3f} m, worst anchor {worst_anchor[-1]:.3f} m, rejected {m['ranges_rejected']}")
    med = float(np.median(ates))
    print(f"median final ATE {med:.3f} m, worst {max(ates):.3f} m ({max(ates) / med:.2f}x median), worst anchor {max(worst_anchor):.3f} m")


def bench_factor(args):
    import gtsam
    from rosam.smoother import factors as F
    n = gtsam.noiseModel.Isotropic.Sigma(1, 0.5)
    v = gtsam.Values()
    v.insert(1, gtsam.Pose2(0, 0, 0.3)); v.insert(2, np.array([5.0, 1.0])); v.insert(3, np.array([1.0, 0.0])); v.insert(4, 0.0)
    custom = [F.calibrated_range_factor(1, 2, 3, (0.3, 0.1), 10.0, n) for _ in range(5000)]
    native = [gtsam.RangeFactorWithTransformBias2D(1, 2, 4, 10.0, n, gtsam.Pose2(0.3, 0.1, 0)) for _ in range(5000)]
    for name, fs in (("CustomFactor (scale + offset)", custom), ("RangeFactorWithTransformBias2D (offset only)", native)):
        t0 = time.perf_counter()
        for f in fs:
            f.linearize(v)
        t1 = time.perf_counter()
        for f in fs:
            f.error(v)
        t2 = time.perf_counter()
        print(f"{name:46s} linearize {1e6 * (t1 - t0) / len(fs):6.2f} us, error {1e6 * (t2 - t1) / len(fs):6.2f} us")


def timed_process(spec: str, overrides: dict | None = None, estimates: bool = False):
    """rosam over ``spec`` (events read first), every process() call timed: (smoother,
    per-call wall s, per-call CPU s of this thread, calls that ran a window update, CPU s of
    the estimate() calls). ``estimates``: estimate() after each odometry event as well (the
    newest pose's marginal is computed there)."""
    cfg = Config()
    src = open_source(spec, cfg)
    events = list(src)
    sm = Smoother(merge(cfg.rosam, overrides or {}), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    wall, cpu, upd = np.zeros(len(events)), np.zeros(len(events)), np.zeros(len(events), bool)
    process, extra = sm.process, sm.stats.extra
    est_cpu = 0.0
    for n, ev in enumerate(events):
        u = extra["updates"]
        w0, c0 = time.perf_counter(), time.thread_time()
        process(ev)
        cpu[n], wall[n] = time.thread_time() - c0, time.perf_counter() - w0
        upd[n] = extra["updates"] != u
        if estimates and isinstance(ev, OdometryEvent):  # as the runner asks: after each odometry event
            c0 = time.thread_time()
            sm.estimate()
            est_cpu += time.thread_time() - c0
    sm.finish()
    return src, sm, wall, cpu, upd, est_cpu


def floor_stream(spec: str, native: bool = True):
    """The factor stream rosam's window hands gtsam, with native range factors from the start
    (the floor) or, ``native`` False, as rosam's defaults make it (the joint calibration's
    Python range factor until the scale settles): a list of ("make", lag) and ("update",
    graph, values, stamps, remove) operations."""
    from rosam.smoother.window import Window
    ops = []
    make, update = Window._make, Window.solver_update

    def rec_make(self):
        ops.append(("make", self.lag))
        return make(self)

    def rec_update(self, graph, values, stamps):
        ops.append(("update", gtsam_copy(graph), gtsam_copy(values), dict(stamps), list(self._remove_next)))
        return update(self, graph, values, stamps)

    Window._make, Window.solver_update = rec_make, rec_update
    try:
        timed_process(spec, {"range": {"scale_sigma_native": 1.0}} if native else None)
    finally:
        Window._make, Window.solver_update = make, update
    return ops


def gtsam_copy(obj):
    import gtsam
    return gtsam.NonlinearFactorGraph(obj) if isinstance(obj, gtsam.NonlinearFactorGraph) else gtsam.Values(obj)


def replay(ops, cfg, read_newest: bool = False):
    """The stream on bare IncrementalFixedLagSmoothers: (CPU s, wall s) of the update calls.
    ``read_newest``: after each update also read the newest pose, as an online estimator must
    to output it (iSAM2 back-substitutes lazily, on that read)."""
    import gtsam
    cpu = wall = 0.0
    isam = None
    for op in ops:
        if op[0] == "make":
            isam = fixed_lag_smoother(cfg.window, op[1])
            continue
        _, graph, values, stamps, remove = op
        w0, c0 = time.perf_counter(), time.thread_time()
        if remove:
            isam.update(graph, values, stamps, remove)
        else:
            isam.update(graph, values, stamps)
        if read_newest:
            isam.calculateEstimatePose2(max(k for k in stamps if gtsam.Symbol(k).chr() == ord("x")))
        cpu, wall = cpu + time.thread_time() - c0, wall + time.perf_counter() - w0
    return cpu, wall


def minimal_driver(events, start, anchors: dict, calib, cfg):
    """The least a Python estimator pays on this stream: odometry composed in floats,
    keyframes as rosam makes them, native factors with shared noise models on ranges
    corrected by a known calibration, anchors known (rosam's final ones, so the frame is
    its own), one update per keyframe with a range (as rosam's window), the newest pose read
    after each; no validation, anchor initialisation, gating, calibration or marginals.
    Returns (CPU s of the whole loop, CPU s of its update and read calls, updates)."""
    import gtsam
    from rosam.smoother.graph import L, X
    NM = gtsam.noiseModel
    w = cfg.window
    isam = fixed_lag_smoother(w, w.lag_s)
    odo = NM.Diagonal.Sigmas(np.array([0.05, 0.05, 0.02]))
    rng = NM.Robust.Create(NM.mEstimator.Huber.Create(cfg.range.robust_k), NM.Isotropic.Sigma(1, cfg.range.sigma))
    key = {a: L(j) for j, a in enumerate(anchors)}
    s, b = calib
    t0 = events[0].t
    g, v, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {X(0): t0}
    g.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*start), NM.Diagonal.Sigmas(np.array([0.1, 0.1, 0.05]))))
    v.insert(X(0), gtsam.Pose2(*start))
    for a, k in key.items():
        g.add(gtsam.PriorFactorPoint2(k, np.asarray(anchors[a], float), NM.Isotropic.Sigma(2, 0.3)))
        v.insert(k, np.asarray(anchors[a], float))
    cos, sin, hypot = math.cos, math.sin, math.hypot
    i, x, y, th, dist, t_kf, t_solved = 0, 0.0, 0.0, 0.0, 0.0, t0, t0
    guess = tuple(start)
    pending = []
    solver = 0.0
    updates = 0
    c_start = time.thread_time()
    for ev in events:
        if type(ev) is OdometryEvent:
            c, sn = cos(th), sin(th)
            x, y, th = x + c * ev.dx - sn * ev.dy, y + sn * ev.dx + c * ev.dy, th + ev.dtheta
            dist += hypot(ev.dx, ev.dy)
            if ev.t - t_kf < w.keyframe_s and dist < w.keyframe_m:
                continue
            i += 1
            g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), gtsam.Pose2(x, y, th), odo))
            for k, r in pending:
                g.add(gtsam.RangeFactor2D(X(i - 1), k, r, rng))
            gc, gs = cos(guess[2]), sin(guess[2])
            guess = (guess[0] + gc * x - gs * y, guess[1] + gs * x + gc * y, guess[2] + th)
            v.insert(X(i), gtsam.Pose2(*guess))
            stamps[X(i)] = ev.t
            x = y = th = dist = 0.0
            t_kf = ev.t
            if pending or ev.t - t_solved >= w.odometry_only_wait_s:
                for k in key.values():
                    stamps[k] = ev.t
                c0 = time.thread_time()
                isam.update(g, v, stamps)
                q = isam.calculateEstimatePose2(X(i))
                solver += time.thread_time() - c0
                guess = (q.x(), q.y(), q.theta())
                updates += 1
                t_solved = ev.t
                g, v, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
            pending = []
        elif ev.anchor in key:
            pending.append((key[ev.anchor], (ev.range - b) / s))
    return time.thread_time() - c_start, solver, updates


def whole_run(spec: str, cache: str | None = None, pycache: str | None = None):
    """`rosam run SPEC` as a user runs it: (process wall s, estimator wall s incl. refine).
    ``cache``: the XDG cache folder (a fresh one is a first run: Plaza's .mat read by scipy).
    ``pycache``: a folder for Python's bytecode cache (PYTHONPYCACHEPREFIX), written by the
    first run and read by the next, as Python does by default; None: this environment's own
    setting (a machine with PYTHONDONTWRITEBYTECODE=1 and an editable install compiles
    rosam's modules at every start)."""
    import json
    import os
    import subprocess
    import sys
    import tempfile
    env = dict(os.environ, **({"XDG_CACHE_HOME": cache} if cache else {}))
    if pycache:
        env["PYTHONPYCACHEPREFIX"] = pycache
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    with tempfile.TemporaryDirectory() as out:
        w0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rosam", "run", spec, "-e", "rosam", "--no-progress", "--out", out],
                       check=True, capture_output=True, env=env)
        total = time.perf_counter() - w0
        m = json.loads(open(os.path.join(out, "metrics.json")).read())
    e = m["estimators"]["rosam"]
    return total, e["wall_s"] + (e.get("refine_s") or 0.0)


def bench_whole(spec: str = "plaza2") -> None:
    """`rosam run` whole process against its estimator's time, median of 5 runs, with
    Python's default bytecode cache (what a user's second and later runs get) and with this
    environment's own setting; and a first run, before Plaza's arrays are in the cache."""
    import os
    import tempfile

    def median_of_5(pycache):
        runs = [whole_run(spec, pycache=pycache) for _ in range(5)]
        return (float(np.median([r[0] for r in runs])), float(np.median([r[1] for r in runs])),
                float(np.median([r[0] / r[1] for r in runs])))

    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as pycache:
        first = whole_run(spec, cache)  # Plaza's cache written (the bytecode as this environment does)
        whole_run(spec, pycache=pycache)  # the bytecode cache written
        with_pyc, without = median_of_5(pycache), median_of_5(None)
    print(f"`rosam run {spec}` (median of 5): whole process {with_pyc[0]:.2f} s wall, estimator {with_pyc[1]:.2f} s: "
          f"ratio {with_pyc[2]:.2f} (target <= 1.3); with this environment's PYTHONDONTWRITEBYTECODE="
          f"{os.environ.get('PYTHONDONTWRITEBYTECODE', '(unset)')} {without[0]:.2f} s vs "
          f"{without[1]:.2f} s: ratio {without[2]:.2f}; a first run (Plaza's arrays not yet cached) "
          f"{first[0]:.2f} s vs {first[1]:.2f} s: ratio {first[0] / first[1]:.2f}")


class PartTimer:
    """CPU time of this thread in named methods, each exclusive of the others it calls (the
    start-up's own solver update is counted as the solver's, not the start-up's)."""

    def __init__(self, parts: dict):
        self.parts = parts  # label -> (class, method name)
        self.spent = {label: 0.0 for label in parts}
        self._stack: list[list] = []
        self._originals = {label: getattr(cls, name) for label, (cls, name) in parts.items()}

    def _wrap(self, label):
        original, spent, stack = self._originals[label], self.spent, self._stack

        def call(*a, **k):
            frame = [time.thread_time(), 0.0]  # start, time spent in timed callees
            stack.append(frame)
            try:
                return original(*a, **k)
            finally:
                stack.pop()
                total = time.thread_time() - frame[0]
                spent[label] += total - frame[1]
                if stack:
                    stack[-1][1] += total
        return call

    def __enter__(self):
        self.spent.update({label: 0.0 for label in self.parts})
        for label, (cls, name) in self.parts.items():
            setattr(cls, name, self._wrap(label))
        return self

    def __exit__(self, *exc):
        for label, (cls, name) in self.parts.items():
            setattr(cls, name, self._originals[label])


FEW = ("marginals", "startup", "anchor_fits", "scale_refits", "rebuilds")  # rebuilds: Window.recover, what a
# rebuild (a re-fitted scale, a moved anchor) and a failure recovery run, the solver's update apart


def bench_hot(args):
    from range_isam_example import run_example
    from rosam.core.trajectory import Trajectory
    from rosam.smoother.anchor_init import AnchorInitializer
    from rosam.smoother.scale import ScaleFit
    from rosam.smoother.startup import Startup
    from rosam.smoother.window import Window
    # rosam's parts the minimal driver has nothing of, which run a few hundred times in all
    # (the rest of rosam's Python runs per event, keyframe or update).
    timer = PartTimer({"solver_update": (Window, "solver_update"), "marginals": (Window, "marginals"),
                       "startup": (Startup, "batch"), "anchor_fits": (AnchorInitializer, "_solve"),
                       "scale_refits": (ScaleFit, "refit"), "rebuilds": (Window, "recover")})
    parts = timer.spent

    # Each figure is the median of --repeat runs, the three interleaved (the machine's load
    # moves between them; the example's own time moves 2.2-3.1 s from one run to the next).
    rows = []
    ops = floor_stream(args.source)
    own_ops = floor_stream(args.source, native=False)
    events = list(open_source(args.source, Config()))
    for _ in range(args.repeat):
        with timer:
            src, sm, wall, cpu, upd, e_cpu = timed_process(args.source, estimates=True)
        f_cpu, f_wall = replay(ops, Config().rosam)
        fr_cpu, _ = replay(ops, Config().rosam, read_newest=True)
        own_cpu, _ = replay(own_ops, Config().rosam)
        c0 = time.process_time()
        ex_wall, ex_rows = run_example(open_source(args.source, None))
        ex_cpu = time.process_time() - c0
        cal = next(iter(sm.anchors.calib.values()), (1.0, 0.0))
        md_cpu, md_solver, md_updates = minimal_driver(events, sm.track.start, dict(sm.anchors.xy),
                                                       (float(cal[0]), float(cal[1])), Config().rosam)
        rows.append(dict(r_cpu=float(cpu.sum()), r_wall=float(wall.sum()), upd=parts["solver_update"], e_cpu=e_cpu, f_cpu=f_cpu, f_wall=f_wall, fr_cpu=fr_cpu, own_cpu=own_cpu,
                         ex_wall=ex_wall, ex_cpu=ex_cpu, p50=pct(cpu[upd], 50), p99=pct(cpu[upd], 99),
                         w99=pct(wall[upd], 99), slowest=1e3 * cpu.max(),
                         to_floor=float(cpu.sum()) / f_cpu, to_example=float(cpu.sum()) / ex_cpu,
                         md_cpu=md_cpu, md_solver=md_solver, md_updates=md_updates, md_ratio=md_cpu / md_solver,
                         **{k: parts[k] for k in FEW}, few=sum(parts[k] for k in FEW)))
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    m_online = ate(sm.final_trajectory(), src.meta.ground_truth)[0]
    ex_ate = ate(Trajectory(ex_rows[:, 0], ex_rows[:, 1:]), src.meta.ground_truth)[0]
    print(f"{args.source} without refine, medians of {args.repeat} runs: CPU time of this thread "
          "(the figure on a shared machine)")
    print(f"  rosam process() total          CPU {med['r_cpu']:6.2f} s  (wall {med['r_wall']:.2f} s; final ATE {m_online:.3f} m; "
          f"{sum(o[0] == 'update' for o in ops)} updates)")
    print(f"    of which gtsam's update {med['upd']:.2f} s, the periodic marginals {med['marginals']:.2f} s, "
          f"the rest (rosam's Python, factor building, the window read) {med['r_cpu'] - med['upd'] - med['marginals']:.2f} s")
    print(f"  rosam estimate() after each odometry event (as the runner asks) CPU {med['e_cpu']:6.2f} s")
    print(f"  gtsam-alone floor (replay)     CPU {med['f_cpu']:6.2f} s  (wall {med['f_wall']:.2f} s)")
    print(f"    the same replay reading the newest pose after each update: CPU {med['fr_cpu']:6.2f} s")
    print(f"    rosam's own stream replayed so (the joint calibration's Python range factor until the scale "
          f"settles, {sm.stats.extra.get('native_ranges_after_s', float('nan')):.0f} s into the run): CPU {med['own_cpu']:6.2f} s")
    print(f"  a minimal Python driver (minimal_driver: native factors, known anchors and calibration) CPU "
          f"{med['md_cpu']:.2f} s, of which its update and read {med['md_solver']:.2f} s ({med['md_updates']:.0f} "
          f"updates): ratio {med['md_ratio']:.2f}")
    per_event = med["r_cpu"] - med["upd"] - med["few"]
    print(f"  rosam's parts that run a few hundred times in all, which the driver has none of: "
          + ", ".join(f"{k.replace('_', ' ')} {med[k]:.3f} s" for k in FEW) + f": {med['few']:.2f} s; "
          f"the rest of rosam's Python (per event, keyframe and update) {per_event:.2f} s")
    print(f"    the driver plus those parts: CPU {med['md_cpu'] + med['few']:.2f} s = "
          f"{(med['md_cpu'] + med['few']) / med['f_cpu']:.2f} x the floor (1.5 x the floor: {1.5 * med['f_cpu']:.2f} s)")
    print(f"    rosam's gtsam update plus those parts, as if the rest of its Python cost nothing: CPU "
          f"{med['upd'] + med['few']:.2f} s = {(med['upd'] + med['few']) / med['f_cpu']:.2f} x the floor")
    print(f"  GTSAM RangeISAMExample port    CPU {med['ex_cpu']:6.2f} s  (wall {med['ex_wall']:.2f} s; ATE {ex_ate:.3f} m)")
    print(f"  rosam / floor                  CPU {med['to_floor']:6.2f}     (target <= 1.5; runs "
          + ", ".join(f"{r['to_floor']:.2f}" for r in rows) + ")")
    print(f"  rosam / example                CPU {med['to_example']:6.2f}     (target <= 0.5; runs "
          + ", ".join(f"{r['to_example']:.2f}" for r in rows) + ")")
    print(f"  per-update p50 / p99           CPU {med['p50']:.2f} / {med['p99']:.2f} ms (wall p99 {med['w99']:.2f} ms; "
          "target p99 <= 2 ms)")
    print(f"  slowest process() call         CPU {med['slowest']:.1f} ms")
    bench_whole("plaza2")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="?", default="hot", choices=["hot", "plaza", "long", "nlos", "factor"])
    ap.add_argument("--source", default="plaza1")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3, help="runs of `hot` whose medians are reported")
    ap.add_argument("--long-source", default="sim:long", help="source of the `long` benchmark")
    args = ap.parse_args()
    {"hot": bench_hot, "plaza": bench_plaza, "long": bench_long, "nlos": bench_nlos, "factor": bench_factor}[args.what](args)


if __name__ == "__main__":
    main()
