"""Cost of anchor initialisation: one multilateration (every hypothesis) at batch sizes 50 and 150 (median of
repeats), and the online cost of AnchorInitializer.try_initialize over Plaza's first 120 s
(called at every range until each beacon is fixed, as the smoother does).

    .venv/bin/python scripts/bench_anchor_init.py
"""
from __future__ import annotations

import time

import numpy as np

from rosam.core.hypotheses import find_hypotheses
from rosam.smoother.anchor_init import AnchorInitializer


def bench_multilaterate(n: int, repeats: int = 30) -> float:
    rng = np.random.default_rng(0)
    th = np.linspace(0.0, 1.5 * np.pi, n)
    path = np.stack([10 * np.cos(th), 10 * np.sin(th)], axis=1)
    r = np.linalg.norm(path - [25.0, 5.0], axis=1) + rng.normal(0, 0.5, n)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        find_hypotheses(path, r, 0.5)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_plaza(name: str, seconds: float = 120.0) -> dict:
    from rosam.deadreckoning import dead_reckoned_ranges
    from rosam.sources import open_source

    src = open_source(name, None)
    init, done, calls = AnchorInitializer(), set(), []
    for ev, xy in dead_reckoned_ranges(src, src.meta.start_pose, seconds):
        init.add(ev.anchor, xy, ev.range, ev.t)
        if ev.anchor in done:
            continue
        t = time.perf_counter()
        if init.try_initialize(ev.anchor) is not None:
            done.add(ev.anchor)
        calls.append(time.perf_counter() - t)
    c = np.array(calls)
    return {"calls": len(c), "solves": init.solves, "total_ms": 1e3 * c.sum(),
            "median_call_ms": 1e3 * np.median(c), "max_call_ms": 1e3 * c.max(), "fixed": len(done)}


if __name__ == "__main__":
    for n in (50, 150):
        print(f"multilaterate N={n}: median {1e3 * bench_multilaterate(n):.2f} ms")
    for name in ("plaza1", "plaza2"):
        b = bench_plaza(name)
        print(f"{name} first 120 s: {b['fixed']} beacons fixed, {b['calls']} calls, {b['solves']} solves, "
              f"total {b['total_ms']:.0f} ms, median call {b['median_call_ms']:.3f} ms, max {b['max_call_ms']:.1f} ms")
