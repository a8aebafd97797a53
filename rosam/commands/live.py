"""`rosam live`: run the estimators on a serial UWB stream, poses as JSON lines on stdout.

    rosam live --port /dev/ttyACM0 --init --estimator both --record run.jsonl   # format found by itself

The ports are opened, and read, before anything heavy is imported (the estimators take seconds
to import): bytes that arrive meanwhile are kept with their arrival stamps, not lost.
SIGINT, SIGTERM or SIGHUP (the terminal closed) stops within about a second: the recording is flushed, each estimator's
final trajectory is written as TUM next to the recording (RUN.NAME.tum), exit status 0.
"""
from __future__ import annotations

import math
import signal
import threading
from typing import Any


def add_parser(sub) -> None:
    from rosam.live.formats import AUTO, FORMATS
    p = sub.add_parser("live", help="run the estimators on a live serial UWB stream",
                       description="Read a UWB device on a serial port, run the estimators on its "
                                   "ranges and print one JSON pose per estimator (per tag) per line on stdout.")
    p.add_argument("--port", required=True, help="serial device path (e.g. /dev/ttyACM0)")
    p.add_argument("--format", default=AUTO, choices=[AUTO, *sorted(FORMATS)],
                   help="device output format (default auto: found in the first bytes, and said)")
    tags = p.add_mutually_exclusive_group()
    tags.add_argument("--tag", metavar="ID", help="follow this one tag when the stream carries several "
                                                   "(default: every tag, each from its first range; the others "
                                                   "are counted)")
    tags.add_argument("--tags", metavar="A,B,...", help="follow these tags, named up front: an estimator with a "
                                                        "joint form estimates them together (live.tags)")
    p.add_argument("--odom-tag", metavar="ID", help="whose the --odom-port lines are when the ranges name tags "
                                                    "(default: the followed tag, else the first seen)")
    p.add_argument("--tag-height", type=float, metavar="M", help="tag antenna height (m) for 3-D ranges "
                                                                "(default: the device's own, else estimated)")
    p.add_argument("--baud", type=int, default=None, help="baud rate (default: live.baud, 115200)")
    p.add_argument("--estimator", default="both",
                   help="rosam, ekf, both, or a comma list of registered estimators (default both)")
    p.add_argument("--anchors", metavar="FILE", help="known anchors, one 'id,x,y[,sigma]' line each")
    p.add_argument("--odom-port", metavar="PATH", help="odometry lines (ODOM/VEL): serial path or udp:PORT")
    p.add_argument("--record", metavar="FILE", help="append every received byte to this recording")
    p.add_argument("--viewer", choices=["web", "spawn", "none"], default="none", help="live view (default none)")
    p.add_argument("--viewer-host", default="127.0.0.1", metavar="ADDR",
                   help="address the web viewer listens on (default 127.0.0.1; 0.0.0.0 serves the network, "
                        "with a warning)")
    p.add_argument("--gt", metavar="FILE.tum", help="ground truth on the live clock, for the viewer only "
                                                   "(map and position error; re-read when the file changes)")
    p.add_argument("--config", metavar="FILE", help="TOML config file")
    p.add_argument("--init", action="store_true", help="DWM1001: enter the shell and start `lec` output")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--start-pose", metavar="X,Y,THETA", help="the robot's start pose in the anchors' frame "
                                                            "(default: the estimators' own choice)")
    p.add_argument("--bag-out", metavar="FILE.mcap", help="also write the run as a ROS 2 bag (.mcap or .db3): "
                   "online poses with covariance, /tf, the input, the final paths and anchors")
    p.add_argument("--tum-dir", metavar="DIR", help="where to write the TUM trajectories "
                                                   "(default: next to the recording, else here)")
    p.set_defaults(func=main)


def estimator_names(text: str) -> list[str]:
    from rosam.estimators import parse_estimator_names
    return ["rosam", "ekf"] if text == "both" else parse_estimator_names(text)


def parse_tags(text: str | None) -> list[str] | None:
    from rosam.core.errors import RosamError
    if text is None:
        return None
    tags = [t.strip() for t in text.split(",") if t.strip()]
    if not tags:
        raise RosamError(f"--tags must name at least one tag id (A,B,...), got {text!r}")
    if len(set(tags)) != len(tags):  # one id is one tag: naming it twice is a typo
        raise RosamError(f"--tags names a tag twice: {text!r}")
    return tags


def parse_pose(text: str | None):
    from rosam.core.errors import RosamError
    if text is None:
        return None
    try:
        x, y, th = (float(v) for v in text.split(","))
    except ValueError:
        raise RosamError(f"--start-pose must be X,Y,THETA (metres, radians), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, th)):
        raise RosamError(f"--start-pose must be three finite numbers, got {text!r}")
    return (x, y, th)


def read_anchors(path: str, sigma: float):
    """--anchors FILE, refused when it lists no anchor or a non-finite value."""
    from rosam.core.errors import RosamError
    from rosam.core.validate import anchors_problem
    from rosam.live.anchors_file import load_anchors

    try:
        anchors = load_anchors(path, sigma)
    except UnicodeDecodeError:
        raise RosamError(f"anchors file {path} is not UTF-8 text") from None
    if not anchors:
        raise RosamError(f"anchors file {path} lists no anchor ('id,x,y[,sigma]' lines)")
    problem = anchors_problem(anchors)
    if problem:
        raise RosamError(f"anchors file {path}: {problem}")
    return anchors


def main(args) -> int:
    import dataclasses

    from rosam.live.ports import Ports, check_start

    stop = threading.Event()
    # SIGHUP too: a closed terminal or ssh session must not lose the TUM files and summary
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: stop.set())
    # Options first (a mistake must not wait for a device), then open and read the ports:
    # the imports below take seconds, the device does not wait.
    live = _light_live(args.config)
    anchors = read_anchors(args.anchors, live.anchor_sigma) if args.anchors else []
    start_pose = parse_pose(args.start_pose)
    tags = parse_tags(args.tags)
    check_start(args.odom_port, start_pose, anchors, args.duration, args.baud, args.tum_dir, args.record)
    if args.bag_out:
        from rosam.bagout import check_name
        check_name(args.bag_out)
    ports = Ports(args.port, args.odom_port, args.baud or live.baud, live, args.init, stop)
    try:
        from rosam.config import load_config
        from rosam.live.loop import LiveOptions, run_live

        config = load_config(args.config)
        changes: dict[str, Any] = {k: v for k, v in (("tag", args.tag), ("tags", tags), ("odom_tag", args.odom_tag),
                                     ("tag_height", args.tag_height)) if v is not None}
        if args.tag is not None:  # --tag on the command line wins over a config file's tags list
            changes["tags"] = None
        config = dataclasses.replace(config, live=dataclasses.replace(config.live, **changes))
        opts = LiveOptions(port=args.port, device_format=args.format, estimators=estimator_names(args.estimator),
                           baud=args.baud, anchors=anchors, odom_port=args.odom_port, record=args.record,
                           viewer=args.viewer, init=args.init, duration_s=args.duration, tum_dir=args.tum_dir,
                           start_pose=start_pose, viewer_host=args.viewer_host, gt=args.gt, bag_out=args.bag_out)
    except BaseException:
        ports.close()
        raise
    from rosam.live.heap import return_freed_memory

    return_freed_memory()  # a run of days: freed temporaries go back to the OS (rosam.live.heap)
    bank = run_live(opts, config, stop, ports=ports)
    return 2 if bank.failures else 0  # the recording or a TUM file could not be written


def _light_live(config_path: str | None = None):
    """The [live] settings the ports need before the full configuration loads (that waits
    until the ports are open); a bad file is reported by the full load right after."""
    from rosam.live.config import LiveConfig
    if config_path:
        try:
            import tomllib

            from rosam.config import from_dict
            with open(config_path, "rb") as f:
                return from_dict(LiveConfig, tomllib.load(f).get("live", {}), "live")
        except Exception:  # noqa: BLE001 - the full load names the problem
            pass
    return LiveConfig()

