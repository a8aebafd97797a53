"""Latency of `rosam live`: from a line's arrival (its monotonic stamp) to its pose flushed
on stdout, per estimator, at 4 anchors x 20 Hz (the seed's sim through a virtual device).

    .venv/bin/python scripts/bench_live_latency.py [--format csv] [--seconds 30]

Each estimator runs alone (the latency a user of one estimator sees), then both together
(the second one printed waits for the first). Target: p99 <= 20 ms.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import threading
from pathlib import Path

import numpy as np

from rosam.config import load_config
from rosam.core.source import KnownAnchor
from rosam.live.loop import LiveOptions, check_estimators, run_live
from rosam.live.simdevice import DeviceOptions, SimDevice
from rosam.sources import open_source


def bench(names, fmt, seconds, config):
    src = open_source(f"sim:default?duration_s={seconds}", config)
    link = Path(tempfile.mkdtemp(prefix="rosam-bench-")) / "uwb"
    dev = SimDevice(src, DeviceOptions(fmt, wait_reader_s=30.0), link, link.with_name("odom"), log=lambda m: None)
    # dwm1001 lines carry the anchor positions; other formats get them as an anchors file would
    anchors = [KnownAnchor(dev.ids[k], x, y, 0.05) for k, (x, y) in dev.anchor_xy.items()] if fmt != "dwm1001" else []
    stop = threading.Event()

    def device():
        dev.run()
        stop.set()

    threading.Thread(target=device, daemon=True).start()
    opts = LiveOptions(port=str(link), device_format=fmt, estimators=names, anchors=anchors,
                       odom_port=str(dev.odom.link), start_pose=src.meta.start_pose, tum_dir=str(link.parent))
    with open(os.devnull, "w") as out, open(os.devnull, "w") as err:
        bank = run_live(opts, config, stop, out=out, err=err)
    dev.close()
    return bank.latencies


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--format", default="csv", help="device format written by the virtual device (default csv)")
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    config = load_config()
    print(f"format {args.format}, 4 anchors x 20 Hz, 10 Hz odometry, {args.seconds:.0f} s per run")
    for names in (["ekf"], ["rosam"], ["rosam", "ekf"]):
        try:
            check_estimators(names)
        except Exception as e:  # noqa: BLE001
            print(f"{'+'.join(names)}: skipped ({e})")
            continue
        lat = bench(names, args.format, args.seconds, config)
        for n, v in lat.items():
            ms = np.asarray(v) * 1e3
            print(f"{'+'.join(names):>10} {n:>6}: {len(ms)} poses, median {np.median(ms):.2f} ms, "
                  f"p99 {np.percentile(ms, 99):.2f} ms, max {ms.max():.2f} ms")


if __name__ == "__main__":
    main()
