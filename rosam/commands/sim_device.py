"""`rosam sim-device`: a virtual UWB device on a pseudo-terminal, for demos and tests.

    rosam sim-device --format dwm1001 --scenario default --speed 1 --gt gt.tum
    # prints "uwb: /tmp/rosam-sim-1234/uwb"; then, in another shell:
    rosam live --port /tmp/rosam-sim-1234/uwb --format dwm1001

The printed path is a symlink to the pty; a simulated unplug (--unplug-at) replaces the pty
behind it, as a device re-enumerating would.
"""
from __future__ import annotations

import signal
import sys
import tempfile
from pathlib import Path


def add_parser(sub) -> None:
    from rosam.live.formats import FORMATS
    writable = sorted(FORMATS)  # every format module has an `encode` beside its parser
    p = sub.add_parser("sim-device", help="a virtual UWB device on a pseudo-terminal",
                       description="Write a device format's lines from a sim scenario to a pty in real time.")
    p.add_argument("--format", required=True, choices=writable, help="device output format")
    p.add_argument("--scenario", default="default", help="sim scenario, NAME[?key=value&...] (default default)")
    p.add_argument("--source", help="any source spec instead of a sim scenario (e.g. plaza2)")
    p.add_argument("--tags", type=int, metavar="N", help="N tags in the scenario's field (its n_tags option: "
                   "sim:tags has 4), numbered 0..N-1 in the lines; trek1000, nlink or makerfabs")
    p.add_argument("--speed", type=float, default=1.0, help="time scale: 2 plays twice as fast (default 1)")
    p.add_argument("--gt", metavar="FILE", help="write ground truth (TUM, live clock) here, anchors to FILE.anchors")
    p.add_argument("--odom", action="store_true", help="also write ODOM lines on a second pty")
    p.add_argument("--link", metavar="PATH", help="symlink path for the device (default: a temp dir)")
    p.add_argument("--garbage", type=float, default=0.0, metavar="P", help="garbage line after a line with probability P")
    p.add_argument("--outliers", type=float, default=0.0, metavar="P", help="add 1-5 m to a range with probability P")
    p.add_argument("--unplug-at", type=float, metavar="S", help="simulate an unplug S source seconds in")
    p.add_argument("--unplug-for", type=float, default=1.0, metavar="S", help="unplugged for S seconds (default 1)")
    p.add_argument("--wait-reader", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a reader to open the port before starting")
    p.add_argument("--seed", type=int, default=0, help="seed of garbage and outliers")
    p.add_argument("--config", metavar="FILE", help="TOML config file")
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.config import load_config
    from rosam.core.errors import RosamError
    from rosam.live.simdevice import DeviceOptions, SimDevice
    from rosam.sources import open_source

    if args.speed <= 0:
        raise RosamError("--speed must be positive")
    config = load_config(args.config)
    spec = args.source or f"sim:{args.scenario}"
    if args.tags is not None:
        if args.source:
            raise RosamError("--tags sets a sim scenario's n_tags; a --source names its own robots")
        if args.tags < 1:
            raise RosamError(f"--tags must be 1 or more, got {args.tags}")
        spec += ("&" if "?" in spec else "?") + f"n_tags={args.tags}"
    source = open_source(spec, config)
    link = Path(args.link) if args.link else Path(tempfile.mkdtemp(prefix="rosam-sim-")) / "uwb"
    opts = DeviceOptions(args.format, args.speed, args.garbage, args.outliers, args.unplug_at,
                         args.unplug_for, seed=args.seed, wait_reader_s=args.wait_reader, gt_path=args.gt)
    log = lambda m: print(f"rosam sim-device: {m}", file=sys.stderr, flush=True)  # noqa: E731
    dev = SimDevice(source, opts, link, link.with_name(link.name + "-odom") if args.odom else None, log)
    print(f"uwb: {link}", flush=True)
    if dev.odom:
        print(f"odom: {dev.odom.link}", flush=True)
        if dev.tag_ids:
            log("the odometry is tag 0's (rosam live --odom-tag 0)")
    if source.meta.start_pose is not None:
        print("start: " + ",".join(repr(float(v)) for v in source.meta.start_pose), flush=True)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        dev.run()
        log(f"done: {dev.lines} lines written, {dev.uwb.dropped} bytes dropped")
    except KeyboardInterrupt:
        log(f"stopped after {dev.lines} lines")
    finally:
        if args.gt:
            dev.write_ground_truth(Path(args.gt))
        dev.close()
    print("done", flush=True)
    return 0
