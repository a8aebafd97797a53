"""How fast the simulator streams, and that `sim:long` streams in flat memory.

    .venv/bin/python scripts/bench_sim.py [--repeat 5]

Prints, per case, the median wall time to open the source and to iterate all its events,
the event rate, and the peak Python heap while iterating (tracemalloc, measured in a
separate pass so it does not slow the timed ones).
"""
from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

from rosam.config import Config
from rosam.sources import open_source

CASES = [
    "sim",                                                   # the seed's 120 s
    "sim?duration_s=2000",                                   # Plaza-sized
    "sim?duration_s=120&n_anchors=64&layout=grid&field_size=20",
    "sim:long",                                              # 19330 s, ten times Plaza1
]


def timed(spec: str) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    src = open_source(spec, Config())
    t1 = time.perf_counter()
    n = sum(1 for _ in src)
    return t1 - t0, time.perf_counter() - t1, n


def peak_heap_mb(spec: str) -> float:
    src = open_source(spec, Config())  # ground truth arrays are allocated here, not counted
    tracemalloc.start()
    for _ in src:
        pass
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"{'source':58s} {'open s':>7s} {'iterate s':>9s} {'events':>8s} {'Mev/s':>6s} {'peak MB':>7s}")
    for spec in CASES:
        runs = [timed(spec) for _ in range(args.repeat)]
        t_open = statistics.median(r[0] for r in runs)
        t_iter = statistics.median(r[1] for r in runs)
        n = runs[0][2]
        print(f"{spec:58s} {t_open:7.3f} {t_iter:9.3f} {n:8d} {n / t_iter / 1e6:6.2f} {peak_heap_mb(spec):7.2f}")


if __name__ == "__main__":
    main()
