"""Latency of `rosam live`: from a line's arrival (its monotonic stamp) to its pose flushed
on stdout, per estimator, at 4 anchors x 20 Hz (the seed's sim through a virtual device).

    .venv/bin/python scripts/bench_live_latency.py [--format csv] [--seconds 30]

Each estimator runs alone (the latency a user of one estimator sees), then both together.
Target: p99 <= 20 ms. ``on_device`` is the one harness that plays a source through the
virtual device into `rosam live`'s loop (scripts/bench_range_only.py and bench_speed.py use
it too).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rosam.config import load_config
from rosam.core.source import KnownAnchor
from rosam.live.loop import LiveOptions, check_estimators, run_live
from rosam.live.simdevice import DeviceOptions, SimDevice
from rosam.sources import open_source


def on_device(spec: str, names: list[str], fmt: str, config, as_user: bool = False, odometry: bool = True,
              keep_poses: bool = False, anchors_file: bool = True, tail_s: float = 3.0):
    """(the live run's EstimatorBank, the device): ``spec`` written in real time by the
    virtual device in format ``fmt`` and read by `rosam live`'s loop until the device ends.
    ``as_user``: started as a user would (no start pose; the anchors only from the device's
    lines, so dwm1001 only); else given the source's start pose and, for formats that do not
    carry them, the anchors as an anchors file would (``anchors_file=False``: not, as for
    a map to be found). ``keep_poses``: the poses kept in ``bank.poses`` rather than printed
    (then no latencies are measured). The run stops ``tail_s`` after the device's last line,
    so an estimator that is behind still prints the poses of what it was given (the stop's
    own budget is 0.8 s: the latencies of a backlog it drops would go uncounted)."""
    src = open_source(spec, config)
    link = Path(tempfile.mkdtemp(prefix="rosam-bench-")) / "uwb"
    dev = SimDevice(src, DeviceOptions(fmt, wait_reader_s=30.0), link, link.with_name("odom") if odometry else None,
                    log=lambda m: None)
    anchors = [] if as_user or fmt == "dwm1001" or not anchors_file else \
        [KnownAnchor(dev.ids[k], x, y, 0.05) for k, (x, y) in dev.anchor_xy.items() if k in dev.ids]
    stop = threading.Event()

    def device():
        dev.run()
        time.sleep(tail_s)
        stop.set()

    threading.Thread(target=device, daemon=True).start()
    opts = LiveOptions(port=str(link), device_format=fmt, estimators=names, anchors=anchors,
                       odom_port=str(dev.odom.link) if dev.odom else None,
                       start_pose=None if as_user else src.meta.start_pose, tum_dir=str(link.parent))
    with open(os.devnull, "w") as out, open(os.devnull, "w") as err:
        bank = run_live(opts, config, stop, out=None if keep_poses else out, err=err)
    dev.close()
    return bank, dev


def latency_ms(bank) -> dict[str, dict]:
    """Per estimator: poses, median, p99 and max line-to-pose latency (ms)."""
    out = {}
    for n, ring in bank.latencies.items():
        ms = np.asarray(ring.values()) * 1e3
        out[n] = {"poses": int(len(ms)), "median": float(np.median(ms)) if len(ms) else None,
                  "p99": float(np.percentile(ms, 99)) if len(ms) else None, "max": float(ms.max()) if len(ms) else None}
    return out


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
        bank, _ = on_device(f"sim:default?duration_s={args.seconds}", names, args.format, config)
        for n, v in latency_ms(bank).items():
            print(f"{'+'.join(names):>10} {n:>6}: {v['poses']} poses, median {v['median']:.2f} ms, "
                  f"p99 {v['p99']:.2f} ms, max {v['max']:.2f} ms")


if __name__ == "__main__":
    main()
