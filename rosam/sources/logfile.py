"""rosam's own log format: JSON Lines, one header line with the metadata, one line per event.

    {"format": "rosam-log", "version": 2, "meta": {...}}
    {"type": "odom", "t": 12.3, "dx": 0.05, "dy": 0.0, "dtheta": -0.001, "cov": null}
    {"type": "range", "t": 12.31, "anchor": "0CA8", "range": 4.2, "sigma": null}
    {"type": "range", "t": 12.41, "anchor": "0CA8", "range": 4.1, "sigma": null, "signal": {"rx_dbm": -80.5}}

Version 2 odometry is the body-frame SE(2) increment with an optional 3x3 covariance (a list
of three rows). Version 1 logs (``"distance"``, ``"dheading"``: wheel odometry) still read.
A range the device gave signal quality for carries it as an optional ``"signal"`` object
(rosam.core.events.Signal: ``rx_dbm``, ``fp_dbm``, ``quality``, ``nlos``); it is written only
when present, so a log without it is byte for byte what it was, and readers that predate it
ignore the key: the version stays 2. So does a range's or an increment's optional ``"robot"``
(the tag or robot that made it, e.g. a one-tag device capture's tag id).

Version 3 is a log of several robots (the source's metadata names them: ``robots``, and per
robot ``start_poses`` and ground truth ``ground_truth.robots``): every range and increment names
its ``"robot"``, and a range between two robots is a record of its own,

    {"type": "robot_range", "t": 12.5, "robot": "A", "other": "B", "range": 6.4, "sigma": null}

A reader that predates it would merge the robots' odometry into one chain, hence the new
version; a log of one robot is written as version 2, byte for byte what it was. The version is
decided by the metadata because the header is written before the first event (a source is
streamed, never held whole).

Floats are written with Python's shortest round-trip repr, so write -> read gives back the
very same numbers and a run on the log gives exactly the figures of a run on the source.
Ground truth, when the source has it, travels in the header for evaluation only.

A header whose format is "rosam-recording" (raw bytes recorded by `rosam live`) is handed
to the device-file reader (rosam.replay), which re-parses it with the device parser that read
it live.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Iterable, TextIO

import numpy as np

from rosam.core.errors import SourceError
from rosam.core.events import Event, OdometryEvent, RangeEvent, RobotRangeEvent, Signal
from rosam.core.source import GroundTruth, KnownAnchor, Source, SourceMeta
from rosam.core.trajectory import Trajectory
from rosam.core.validate import number

FORMAT = "rosam-log"
VERSION = 2  # a log of one robot
MULTI_ROBOT_VERSION = 3  # a log of several
READABLE_VERSIONS = (1, 2, 3)


def names_robots(meta: SourceMeta) -> bool:
    """Whether the source is one of several robots (a version 3 log)."""
    gt = meta.ground_truth
    return bool(meta.robots or meta.start_poses or (gt is not None and gt.robots))


def _trajectory_json(traj: Trajectory) -> dict:
    return {"t": traj.t.tolist(), "poses": traj.poses.tolist()}


def _trajectory(d: dict) -> Trajectory:
    return Trajectory(np.array(d["t"], dtype=float), np.array(d["poses"], dtype=float))


def meta_to_json(meta: SourceMeta) -> dict:
    gt = meta.ground_truth
    out = {
        "name": meta.name,
        "finite": meta.finite,
        "start_pose": list(meta.start_pose) if meta.start_pose is not None else None,
        "known_anchors": [{"id": a.id, "x": a.x, "y": a.y, "sigma": a.sigma} for a in meta.known_anchors],
        "description": meta.description,
        "ground_truth": None if gt is None else {
            **_trajectory_json(gt.trajectory),
            "anchors": {k: list(v) for k, v in gt.anchors.items()},
            "valid_from": gt.valid_from,
        },
    }
    # Several robots (version 3): written only when present, so a one-robot header is as it was.
    if meta.robots:
        out["robots"] = list(meta.robots)
    if meta.start_poses:
        out["start_poses"] = {k: list(v) for k, v in meta.start_poses.items()}
    if gt is not None and gt.robots:
        out["ground_truth"]["robots"] = {k: _trajectory_json(v) for k, v in gt.robots.items()}
    return out


def meta_from_json(d: dict, where: str) -> SourceMeta:
    try:
        gt = d.get("ground_truth")
        truth = None if gt is None else GroundTruth(
            trajectory=_trajectory(gt),
            anchors={str(k): (float(v[0]), float(v[1])) for k, v in gt.get("anchors", {}).items()},
            valid_from=gt.get("valid_from"),
            robots={_robot_id(k): _trajectory(v) for k, v in (gt.get("robots") or {}).items()},
        )
        sp = d.get("start_pose")
        return SourceMeta(
            name=str(d.get("name", "log")),
            finite=True,
            start_pose=tuple(float(v) for v in sp) if sp is not None else None,
            known_anchors=[KnownAnchor(str(a["id"]), float(a["x"]), float(a["y"]), float(a["sigma"]))
                           for a in d.get("known_anchors", [])],
            ground_truth=truth,
            description=str(d.get("description", "")),
            robots=[_robot_id(r) for r in _list(d.get("robots"), "robots")],
            start_poses={_robot_id(k): _pose(v) for k, v in (d.get("start_poses") or {}).items()},
        )
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:  # IndexError: an anchor []
        raise SourceError(f"{where}: malformed header metadata ({type(e).__name__}: {e})") from None


def _list(v, what: str) -> list:
    if v is not None and not isinstance(v, list):
        raise ValueError(f"{what} must be a list, got {v!r}")
    return v or []


def _pose(v) -> tuple[float, float, float]:
    pose = tuple(float(x) for x in v)
    if len(pose) != 3:
        raise ValueError(f"a pose is (x, y, theta), got {v!r}")
    return pose


def event_to_json(ev: Event) -> dict:
    if isinstance(ev, RangeEvent):
        rec = {"type": "range", "t": ev.t, "anchor": ev.anchor, "range": ev.range, "sigma": ev.sigma}
    elif isinstance(ev, RobotRangeEvent):
        rec = {"type": "robot_range", "t": ev.t, "robot": ev.robot, "other": ev.other, "range": ev.range,
               "sigma": ev.sigma}
    else:
        cov = None if ev.cov is None else [list(row) for row in ev.cov]
        rec = {"type": "odom", "t": ev.t, "dx": ev.dx, "dy": ev.dy, "dtheta": ev.dtheta, "cov": cov}
    if not isinstance(ev, RobotRangeEvent) and ev.robot is not None:
        rec["robot"] = ev.robot
    if not isinstance(ev, OdometryEvent) and ev.signal is not None:
        rec["signal"] = ev.signal.as_dict()
    return rec


def event_from_json(d: dict) -> Event:
    """Raises KeyError/TypeError/ValueError on a malformed record (the reader counts those).
    Numbers must be JSON numbers: float() would take the string "4.2" and `true` as 1.0."""
    kind = d["type"]
    robot = None if d.get("robot") is None else _robot_id(d["robot"])
    if kind == "range":
        sigma = d.get("sigma")
        return RangeEvent(number(d["t"], "t"), _anchor_id(d["anchor"]), number(d["range"], "range"),
                          None if sigma is None else number(sigma, "sigma"), robot=robot,
                          signal=_signal(d.get("signal")))
    if kind == "robot_range":
        sigma = d.get("sigma")
        return RobotRangeEvent(number(d["t"], "t"), _robot_id(d["robot"]), _robot_id(d["other"]),
                               number(d["range"], "range"), None if sigma is None else number(sigma, "sigma"),
                               signal=_signal(d.get("signal")))
    if kind == "odom":
        if "distance" in d:  # version 1: wheel odometry
            return OdometryEvent.unicycle(number(d["t"], "t"), number(d["distance"], "distance"),
                                          number(d["dheading"], "dheading"), robot=robot)
        cov = d.get("cov")
        if cov is not None:
            cov = tuple(tuple(number(v, "cov") for v in row) for row in cov)
            if len(cov) != 3 or any(len(row) != 3 for row in cov):
                raise ValueError("odometry cov must be 3x3")
        return OdometryEvent(number(d["t"], "t"), number(d["dx"], "dx"), number(d["dy"], "dy"),
                             number(d["dtheta"], "dtheta"), cov, robot=robot)
    raise ValueError(f"unknown event type {kind!r}")


def _signal(d) -> Signal | None:
    if d is None:
        return None
    if not isinstance(d, dict) or set(d) - {"rx_dbm", "fp_dbm", "quality", "nlos"}:
        raise ValueError(f"range signal must be an object of rx_dbm, fp_dbm, quality, nlos; got {d!r}")
    nlos = d.get("nlos")
    if nlos is not None and not isinstance(nlos, bool):
        raise ValueError(f"signal nlos must be true or false, got {nlos!r}")
    return Signal.of(*(None if d.get(k) is None else number(d[k], k) for k in ("rx_dbm", "fp_dbm", "quality")),
                     nlos)


def _anchor_id(v) -> str:
    # ids are text; a JSON integer id (3) is read as "3", anything else is not an id
    if isinstance(v, bool) or not isinstance(v, (str, int)) or not str(v).strip():
        raise ValueError(f"anchor id must be a non-empty string, got {v!r}")
    return str(v)


def _robot_id(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (str, int)) or not str(v).strip():
        raise ValueError(f"robot id must be a non-empty string, got {v!r}")
    return str(v)


def _dumps(obj) -> str:
    # allow_nan=False: a NaN in a log would not be JSON; the stream guard drops NaN anyway.
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def write_log(source: Source, out: TextIO, events: Iterable[Event] | None = None) -> int:
    """Write ``source`` (its metadata, then ``events`` or its own events) as a rosam log."""
    version = MULTI_ROBOT_VERSION if names_robots(source.meta) else VERSION
    out.write(_dumps({"format": FORMAT, "version": version, "meta": meta_to_json(source.meta)}) + "\n")
    n = 0
    for ev in (source if events is None else events):
        rec = event_to_json(ev)
        if not _finite(rec):
            continue
        out.write(_dumps(rec) + "\n")
        n += 1
    return n


def _finite(rec: dict) -> bool:
    vals = (list(rec.values()) + [v for row in (rec.get("cov") or []) for v in row]
            + list((rec.get("signal") or {}).values()))
    return not any(isinstance(v, float) and not math.isfinite(v) for v in vals)


class LogSource(Source):
    def __init__(self, path: Path, meta: SourceMeta, first_line: int):
        super().__init__(meta)
        self.path = path
        self.shown = path  # the name in messages (a pipe is read from its temp copy)
        self._first_line = first_line
        self._twice = sorted({r for r in meta.robots if meta.robots.count(r) > 1})
        meta.robots = list(dict.fromkeys(meta.robots))

    def __iter__(self):
        # Each iteration re-reads the file; problems are counted once per iteration.
        self.problems.clear()
        for r in self._twice:
            self.problems.add("robot listed twice", f"{self.shown}:1: robot {r} is listed twice in the header; once kept")
        named, unnamed = set(self.meta.robots), set()
        with open(self.path, "r", encoding="utf-8", errors="replace") as f:
            for lineno, line in enumerate(f, start=1):
                if lineno < self._first_line or not line.strip():
                    continue
                try:
                    ev = event_from_json(json.loads(line))
                except (ValueError, KeyError, TypeError) as e:
                    truncated = not line.endswith("\n")
                    what = "truncated last line" if truncated else "malformed line"
                    self.problems.add(what, f"{self.shown}:{lineno}: {what} skipped ({e})", fatal=not truncated)
                    continue
                if named:
                    self._note_unnamed(ev, named, unnamed, lineno)
                yield ev

    def _note_unnamed(self, ev: Event, named: set, unnamed: set, lineno: int) -> None:
        """A robot the header does not list (one that joined late, or a typo): said once, its
        events kept."""
        for r in (ev.robot, ev.other) if isinstance(ev, RobotRangeEvent) else (ev.robot,):
            if r is not None and r not in named and r not in unnamed:
                unnamed.add(r)
                self.problems.add("robot not in the header", f"{self.shown}:{lineno}: robot {r} is not among the "
                                  f"header's robots ({', '.join(self.meta.robots)}); its events are kept")


def read_header(path: Path) -> tuple[dict, int]:
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as f:
            first = f.readline()
    except FileNotFoundError:
        raise SourceError(f"log file not found: {path}") from None
    except IsADirectoryError:
        raise SourceError(f"log path is a directory: {path}") from None
    except OSError as e:
        raise SourceError(f"cannot read log file {path}: {e.strerror}") from None
    try:
        header = json.loads(first)
        if not isinstance(header, dict) or "format" not in header:
            raise ValueError("no 'format' key")
    except ValueError as e:
        raise SourceError(f"{path}:1: not a rosam log or recording header ({e})") from None
    return header, 2


def spooled(path: Path):
    """A pipe, FIFO or device read into an anonymous temp file: the readers open a log twice
    (its header, then its events), and a second open of `<(cat log)` lost what the first had
    buffered (62 of 2701 events). Returns (path to read, the temp file to keep open) or
    (``path``, None) for a regular file. A FIFO without a writer blocks: that is said first."""
    import shutil
    import stat
    import sys
    import tempfile

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return path, None  # read_header says what is wrong
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return path, None
    if stat.S_ISFIFO(mode) and not str(path).startswith("/dev/fd/") and not str(path).startswith("/proc/"):
        print(f"rosam: waiting for a writer on FIFO {path} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    try:
        with open(path, "rb") as src:
            tmp = tempfile.TemporaryFile(prefix="rosam-log-")
            shutil.copyfileobj(src, tmp, 1 << 20)
    except OSError as e:
        raise SourceError(f"cannot read log {path}: {e.strerror or e}") from None
    tmp.flush()
    return Path(f"/proc/self/fd/{tmp.fileno()}"), tmp


def open_log(arg, options, config) -> Source:
    path, keep = spooled(Path(arg))
    header, first_line = read_header(path)
    fmt = header.get("format")
    if fmt == "rosam-recording":
        from rosam.replay import open_recording

        src = open_recording(path, header, config)
        src._spool = keep  # the temp file lives as long as the source
        return src
    if fmt != FORMAT:
        raise SourceError(f"{path}:1: unknown log format {fmt!r} (expected {FORMAT!r} or 'rosam-recording')")
    if header.get("version") not in READABLE_VERSIONS:
        raise SourceError(f"{path}:1: log version {header.get('version')!r} is not supported "
                          f"(this rosam reads {', '.join(map(str, READABLE_VERSIONS))})")
    src = LogSource(path, meta_from_json(header.get("meta", {}), f"{arg}:1"), first_line)
    src._spool, src.shown = keep, Path(arg)
    return src
