"""Per-update cost of the reference EKF against the number of anchors (4, 16, 64).

Every anchor is known (sim option known_anchors=true), so the state has 5 + 2 + 2N entries
from the first event; the total range rate is held at 80 Hz whatever N. Prints the median
time of one range update and one odometry prediction, with the smallest-eigenvalue check
after every update (the default) and with it off.

    .venv/bin/python scripts/bench_ekf.py [--duration 10]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from ekf_baseline.ekf import EKF
from rosam.config import load_config
from rosam.core.events import RangeEvent
from rosam.core.source import EstimatorContext
from rosam.sources import open_source


def bench(n: int, duration: float, psd_every: int) -> tuple[float, float, int]:
    cfg = load_config()
    src = open_source(f"sim?n_anchors={n}&known_anchors=true&field_size=20&duration_s={duration}"
                      f"&range_rate={80.0 / n}", cfg)
    ekf = EKF(dataclasses.replace(cfg.ekf, psd_check_every=psd_every), EstimatorContext.from_meta(src.meta))
    rng_t, odo_t = [], []
    for ev in src:
        t0 = time.perf_counter()
        ekf.process(ev)
        (rng_t if isinstance(ev, RangeEvent) else odo_t).append(time.perf_counter() - t0)
    return float(np.median(rng_t)) * 1e3, float(np.median(odo_t)) * 1e3, len(ekf.x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per case")
    args = ap.parse_args()
    print("| anchors | state size | range update, eig check every update (ms) | range update, no check (ms) "
          "| odometry prediction (ms) |")
    print("|---|---|---|---|---|")
    for n in (4, 16, 64):
        r1, o1, size = bench(n, args.duration, 1)
        r0, _, _ = bench(n, args.duration, 0)
        print(f"| {n} | {size} | {r1:.3f} | {r0:.3f} | {o1:.3f} |")


if __name__ == "__main__":
    main()
