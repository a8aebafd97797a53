"""Recordings of `rosam live`: every byte that arrived, with its arrival time, as JSON Lines.

    {"format": "rosam-recording", "version": 1, "device_format": "dwm1001",
     "clock": "CLOCK_MONOTONIC seconds (time.monotonic())", "started_unix": 1700000000.0,
     "port": "/dev/ttyACM0", "odom_port": null, "known_anchors": [{"id","x","y","sigma"}...],
     "start_pose": [x, y, theta] or null,
     "live": {...the [live] settings used...}}
    {"t": 8123.456789, "port": "uwb", "data": "DIST,4,AN0,..."}      text formats: the bytes as
    {"t": 8123.501234, "port": "odom", "data": "ODOM,8123.5,0.05,0.001\\n"}   latin-1 text
    {"t": 8124.000001, "port": "uwb", "b64": "VQEAAg..."}              binary formats: base64
    {"t": 8130.250000, "port": "uwb", "event": "reopened"}             after an unplug/replug

One line per chunk read from a port, written and flushed before the chunk is parsed, so a
crash loses nothing that arrived. The file is opened for append; a second header starts a
new session. Replaying (rosam.replay) feeds the same chunks, with the same stamps and reopen
markers, to the same parsers (``StreamDecoder``), so `rosam run log:FILE` sees exactly the
live run's events. With ``--format auto`` the header says "auto" and the replay finds the
format in the same bytes; each chunk is then written as text when it is text, else base64.
"""
from __future__ import annotations

from collections.abc import Sequence

import base64
import dataclasses
import json
import time
from pathlib import Path

from rosam.core.errors import RosamError
from rosam.core.source import KnownAnchor
from rosam.live.config import LiveConfig

FORMAT = "rosam-recording"
VERSION = 1
CLOCK = "CLOCK_MONOTONIC seconds (time.monotonic())"


def _dumps(obj) -> str:
    return json.dumps(obj, separators=(",", ":"))


class RecordingWriter:
    """Appends chunks to a recording; every line is flushed (not fsynced: a process crash
    loses nothing, a power cut may lose the OS buffer).

    A write that fails (the disk full, a quota, a file-size limit) stops the recording, not
    the run: ``notice`` says so at once, ``failed`` keeps why, and estimation goes on; the
    recording keeps every line written before. (The reader thread used to die of it, poses
    froze, and Ctrl-C gave exit 1 and no TUM.)"""

    def __init__(self, path: str | Path, device_format: str, binary: bool | None, live: LiveConfig,
                 port: str | None = None, odom_port: str | None = None,
                 file_anchors: Sequence[KnownAnchor] = (), start_pose=None, notice=None):
        self.path = Path(path)
        self.binary = binary
        self.notice = notice or (lambda msg: None)
        self.failed: str | None = None
        try:
            self._f = open(self.path, "a", encoding="ascii")
        except OSError as e:
            raise RosamError(f"cannot open recording {path}: {e.strerror}") from None
        self.lines = 0
        self._write({
            "format": FORMAT, "version": VERSION, "device_format": device_format, "clock": CLOCK,
            "started_unix": time.time(), "port": port, "odom_port": odom_port,
            "known_anchors": [dataclasses.asdict(a) for a in file_anchors],
            "start_pose": list(start_pose) if start_pose is not None else None,
            "live": dataclasses.asdict(live),
        })
        if self.failed:
            raise RosamError(f"cannot write recording {path}: {self.failed}")

    def chunk(self, t: float, port: str, data: bytes) -> None:
        binary = _is_binary(data) if self.binary is None else self.binary  # None: format not known yet
        if binary and port == "uwb":
            self._write({"t": t, "port": port, "b64": base64.b64encode(data).decode("ascii")})
        else:
            self._write({"t": t, "port": port, "data": data.decode("latin-1")})

    def marker(self, t: float, port: str, event: str) -> None:
        self._write({"t": t, "port": port, "event": event})

    def _write(self, obj) -> None:
        if self._f.closed:
            return
        try:
            self._f.write(_dumps(obj) + "\n")
            self._f.flush()
        except OSError as e:
            self._stop(e)
            return
        self.lines += 1

    def _stop(self, e: OSError) -> None:
        self.failed = e.strerror or str(e)
        try:
            self._f.close()  # flushes again, fails again, but closes
        except OSError:
            pass
        self.notice(f"recording {self.path} stopped after {self.lines} lines: {self.failed}; "
                    "estimation goes on, the trajectories are written at the end")

    def close(self) -> None:
        if not self._f.closed:
            try:
                self._f.flush()
                self._f.close()
            except OSError as e:
                self._stop(e)


def _is_binary(data: bytes) -> bool:
    return any(b < 32 and b not in (9, 10, 13, 27) or b > 126 for b in data)
