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
ignore the key: the version stays 2.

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
from rosam.core.events import Event, OdometryEvent, RangeEvent, Signal
from rosam.core.source import GroundTruth, KnownAnchor, Source, SourceMeta
from rosam.core.trajectory import Trajectory
from rosam.core.validate import number

FORMAT = "rosam-log"
VERSION = 2
READABLE_VERSIONS = (1, 2)


def meta_to_json(meta: SourceMeta) -> dict:
    gt = meta.ground_truth
    return {
        "name": meta.name,
        "finite": meta.finite,
        "start_pose": list(meta.start_pose) if meta.start_pose is not None else None,
        "known_anchors": [{"id": a.id, "x": a.x, "y": a.y, "sigma": a.sigma} for a in meta.known_anchors],
        "description": meta.description,
        "ground_truth": None if gt is None else {
            "t": gt.trajectory.t.tolist(),
            "poses": gt.trajectory.poses.tolist(),
            "anchors": {k: list(v) for k, v in gt.anchors.items()},
            "valid_from": gt.valid_from,
        },
    }


def meta_from_json(d: dict, where: str) -> SourceMeta:
    try:
        gt = d.get("ground_truth")
        truth = None if gt is None else GroundTruth(
            trajectory=Trajectory(np.array(gt["t"], dtype=float), np.array(gt["poses"], dtype=float)),
            anchors={str(k): (float(v[0]), float(v[1])) for k, v in gt.get("anchors", {}).items()},
            valid_from=gt.get("valid_from"),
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
        )
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:  # IndexError: an anchor []
        raise SourceError(f"{where}: malformed header metadata ({type(e).__name__}: {e})") from None


def event_to_json(ev: Event) -> dict:
    if isinstance(ev, RangeEvent):
        rec = {"type": "range", "t": ev.t, "anchor": ev.anchor, "range": ev.range, "sigma": ev.sigma}
        if ev.signal is not None:
            rec["signal"] = ev.signal.as_dict()
        return rec
    cov = None if ev.cov is None else [list(row) for row in ev.cov]
    return {"type": "odom", "t": ev.t, "dx": ev.dx, "dy": ev.dy, "dtheta": ev.dtheta, "cov": cov}


def event_from_json(d: dict) -> Event:
    """Raises KeyError/TypeError/ValueError on a malformed record (the reader counts those).
    Numbers must be JSON numbers: float() would take the string "4.2" and `true` as 1.0."""
    kind = d["type"]
    if kind == "range":
        sigma = d.get("sigma")
        return RangeEvent(number(d["t"], "t"), _anchor_id(d["anchor"]), number(d["range"], "range"),
                          None if sigma is None else number(sigma, "sigma"), signal=_signal(d.get("signal")))
    if kind == "odom":
        if "distance" in d:  # version 1: wheel odometry
            return OdometryEvent.unicycle(number(d["t"], "t"), number(d["distance"], "distance"),
                                          number(d["dheading"], "dheading"))
        cov = d.get("cov")
        if cov is not None:
            cov = tuple(tuple(number(v, "cov") for v in row) for row in cov)
            if len(cov) != 3 or any(len(row) != 3 for row in cov):
                raise ValueError("odometry cov must be 3x3")
        return OdometryEvent(number(d["t"], "t"), number(d["dx"], "dx"), number(d["dy"], "dy"),
                             number(d["dtheta"], "dtheta"), cov)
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


def _dumps(obj) -> str:
    # allow_nan=False: a NaN in a log would not be JSON; the stream guard drops NaN anyway.
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def write_log(source: Source, out: TextIO, events: Iterable[Event] | None = None) -> int:
    """Write ``source`` (its metadata, then ``events`` or its own events) as a rosam log."""
    out.write(_dumps({"format": FORMAT, "version": VERSION, "meta": meta_to_json(source.meta)}) + "\n")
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

    def __iter__(self):
        # Each iteration re-reads the file; problems are counted once per iteration.
        self.problems.clear()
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
                yield ev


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
