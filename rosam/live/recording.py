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
new session. Replaying feeds the same chunks, with the same stamps and reopen markers, to the
same parsers (``StreamDecoder``), so `rosam run log:FILE` sees exactly the live run's events.
"""
from __future__ import annotations

import base64
import dataclasses
import json
import time
from pathlib import Path
from typing import Iterator

from rosam.core.errors import SourceError
from rosam.core.source import KnownAnchor, Problems, Source, SourceMeta
from rosam.live.config import LiveConfig
from rosam.live.decoder import StreamDecoder

FORMAT = "rosam-recording"
VERSION = 1
CLOCK = "CLOCK_MONOTONIC seconds (time.monotonic())"


def _dumps(obj) -> str:
    return json.dumps(obj, separators=(",", ":"))


class RecordingWriter:
    """Appends chunks to a recording; every line is flushed (not fsynced: a process crash
    loses nothing, a power cut may lose the OS buffer)."""

    def __init__(self, path: str | Path, device_format: str, binary: bool, live: LiveConfig,
                 port: str | None = None, odom_port: str | None = None,
                 file_anchors: list[KnownAnchor] = (), start_pose=None):
        self.path = Path(path)
        self.binary = binary
        try:
            self._f = open(self.path, "a", encoding="ascii")
        except OSError as e:
            from rosam.core.errors import RosamError
            raise RosamError(f"cannot open recording {path}: {e.strerror}") from None
        self.lines = 0
        self._write({
            "format": FORMAT, "version": VERSION, "device_format": device_format, "clock": CLOCK,
            "started_unix": time.time(), "port": port, "odom_port": odom_port,
            "known_anchors": [dataclasses.asdict(a) for a in file_anchors],
            "start_pose": list(start_pose) if start_pose is not None else None,
            "live": dataclasses.asdict(live),
        })

    def chunk(self, t: float, port: str, data: bytes) -> None:
        if self.binary and port == "uwb":
            self._write({"t": t, "port": port, "b64": base64.b64encode(data).decode("ascii")})
        else:
            self._write({"t": t, "port": port, "data": data.decode("latin-1")})

    def marker(self, t: float, port: str, event: str) -> None:
        self._write({"t": t, "port": port, "event": event})

    def _write(self, obj) -> None:
        if self._f.closed:
            return
        self._f.write(_dumps(obj) + "\n")
        self._f.flush()
        self.lines += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def read_records(path: str | Path, problems: Problems) -> Iterator[dict]:
    """Every well-formed line of a recording, headers included (``"format"`` key); broken
    lines (e.g. the last one of a crashed run) are counted and skipped."""
    with open(path, "r", encoding="latin-1") as f:
        for n, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                if not isinstance(rec, dict):
                    raise ValueError("not an object")
                if "format" not in rec:
                    rec["t"] = float(rec["t"])
                    if "event" not in rec:
                        rec["bytes"] = (base64.b64decode(rec["b64"], validate=True) if "b64" in rec
                                        else rec["data"].encode("latin-1"))
            except (ValueError, KeyError, TypeError, AttributeError, UnicodeEncodeError) as e:
                problems.add("recording: broken line", f"{path}:{n}: skipped a broken recording line ({e})")
                continue
            yield rec


def live_config_from_header(header: dict, fallback: LiveConfig) -> LiveConfig:
    """The [live] settings the recording was made with (they decide how lines parse)."""
    from rosam.config import merge
    names = {f.name for f in dataclasses.fields(LiveConfig)}
    saved = {k: v for k, v in (header.get("live") or {}).items() if k in names}
    try:
        return merge(fallback, saved, "live")
    except Exception:  # noqa: BLE001 - a damaged header falls back to the current settings
        return fallback


def _anchors_from_header(header: dict) -> list[KnownAnchor]:
    try:
        return [KnownAnchor(str(a["id"]), float(a["x"]), float(a["y"]), float(a["sigma"]))
                for a in header.get("known_anchors") or []]
    except (KeyError, TypeError, ValueError):
        raise SourceError("recording header: malformed known_anchors") from None


class RecordingSource(Source):
    """A recording replayed as a finite source: same chunks, same stamps, same parsers."""

    def __init__(self, path: Path, header: dict, live: LiveConfig):
        self.path = path
        self.header = header
        self.device_format = str(header.get("device_format"))
        self.live = live
        self.file_anchors = _anchors_from_header(header)
        super().__init__(SourceMeta(name=f"recording:{path.name}", finite=True,
                                    description=f"rosam live recording ({self.device_format})"))
        self.meta.known_anchors = self._scan_start_anchors()
        sp = header.get("start_pose")
        try:
            self.meta.start_pose = None if sp is None else tuple(float(v) for v in sp)[:3]
        except (TypeError, ValueError):
            raise SourceError(f"{path}: malformed start_pose in the recording header") from None

    def _decoder(self, problems: Problems) -> StreamDecoder:
        return StreamDecoder(self.device_format, self.live, self.file_anchors, problems)

    def _scan_start_anchors(self) -> list[KnownAnchor]:
        dec = self._decoder(Problems())
        for _ev in self._events(dec, Problems()):
            if dec.anchors_at_start is not None:  # fixed at the first range, as in the live run
                return dec.anchors_at_start
        return list(self.file_anchors)

    def _events(self, dec: StreamDecoder, problems: Problems):
        sessions = 0
        for rec in read_records(self.path, problems):
            if "format" in rec:
                sessions += 1
                if sessions > 1:  # appended session: nothing carries over from the last one
                    for port in dec.parsers:
                        dec.reopened(port)
                continue
            if "event" in rec:
                if rec["event"] == "reopened":
                    dec.reopened(rec.get("port"))
                continue
            yield from dec.decode(rec["t"], rec.get("port"), rec["bytes"])

    def __iter__(self):
        self.problems = Problems()
        return self._events(self._decoder(self.problems), self.problems)


def open_recording(path, header: dict, config) -> Source:
    """Called by the log reader for a header with ``"format": "rosam-recording"``."""
    path = Path(path)
    from rosam.live.formats import FORMATS
    if header.get("device_format") not in FORMATS:
        raise SourceError(f"{path}: recording of unknown device format {header.get('device_format')!r}")
    base = getattr(config, "live", None) or LiveConfig()
    return RecordingSource(path, header, live_config_from_header(header, base))
