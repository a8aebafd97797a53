"""Reading what a device sent, after the fact: `rosam live` recordings and raw byte captures.

Both go through the live decoder (rosam.live.decoder: the device parsers, tag choice, silence
watch), so a file gives the events the live run gave, or would have. This module is the one
reader the sources (``log:`` for recordings, ``capture:``) and the live replay helpers use;
rosam.live never imports rosam.sources and rosam.sources never imports rosam.live.

A recording stores every chunk with its arrival stamp (rosam.live.recording). A capture is what
`cat /dev/ttyACM0 > file`, minicom or screen logged: bytes without stamps, so record k (a line,
or a binary frame) is stamped k / ``live.capture_rate_hz``. A capture that yields no range at
all is refused at once, naming the format tried and showing how the file begins.
"""
from __future__ import annotations

import base64
import dataclasses
import json
import sys
from pathlib import Path
from typing import Iterator

from rosam.core.errors import SourceError
from rosam.core.source import KnownAnchor, Problems, Source, SourceMeta
from rosam.live.config import LiveConfig, live_knob_problem
from rosam.live.decoder import UWB, StreamDecoder
from rosam.live.formats import AUTO, FORMATS

BINARY_PIECE = 32  # capture bytes fed at once when binary: at most one frame completes per piece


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


def _say(prefix: str):
    return lambda msg: print(f"rosam: {prefix}: {msg}", file=sys.stderr, flush=True)


class DeviceFileSource(Source):
    """A finite source of device bytes decoded by ``StreamDecoder``; subclasses give the chunks:
    every tag's ranges, each naming its tag, unless ``live.tag`` / ``live.tags`` pick some."""

    def __init__(self, path: Path, meta: SourceMeta, device_format: str, live: LiveConfig,
                 file_anchors: list[KnownAnchor] = ()):
        super().__init__(meta)
        self.path, self.device_format, self.live = path, device_format, live
        self.file_anchors = list(file_anchors)

    def decoder(self, problems: Problems, notice=None) -> StreamDecoder:
        return StreamDecoder(self.device_format, self.live, self.file_anchors, problems, notice)

    def chunks(self, problems: Problems):
        """(t, port, bytes) chunks, or (t, port, None) for "reopened" markers, or None for a
        new session (nothing carries over)."""
        raise NotImplementedError

    def _events(self, dec: StreamDecoder, problems: Problems):
        for c in self.chunks(problems):
            if c is None:
                yield from dec.finish()
                for port in dec.parsers:
                    dec.reopened(port)
            elif c[2] is None:
                dec.reopened(c[1])
            else:
                yield from dec.decode(*c)
        yield from dec.finish()

    def scan(self, notice=None):
        """One quiet pass: the anchors known when the first range came, and the decoder."""
        dec = self.decoder(Problems(), notice)
        for _ev in self._events(dec, Problems()):
            pass
        return dec

    def __iter__(self):
        self.problems = Problems()
        return self._events(self.decoder(self.problems), self.problems)


class RecordingSource(DeviceFileSource):
    """A `rosam live` recording replayed: same chunks, same stamps, same parsers."""

    def __init__(self, path: Path, header: dict, live: LiveConfig):
        fmt = str(header.get("device_format"))
        super().__init__(path, SourceMeta(name=f"recording:{path.name}", finite=True,
                                          description=f"rosam live recording ({fmt})"),
                         fmt, live, _anchors_from_header(header))
        self.header = header
        dec = self.scan()
        self.meta.known_anchors = dec.anchors_at_start if dec.anchors_at_start is not None else self.file_anchors
        sp = header.get("start_pose")
        try:
            self.meta.start_pose = None if sp is None else tuple(float(v) for v in sp)[:3]
        except (TypeError, ValueError):
            raise SourceError(f"{path}: malformed start_pose in the recording header") from None
        # as the live run had them: the start pose is the lead tag's, tags named up front run jointly
        self.lead = dec.tags.lead
        if self.lead is not None and self.meta.start_pose is not None:
            self.meta.start_poses = {self.lead: self.meta.start_pose}
        self.meta.robots = list(dec.tags.up_front or [])

    def chunks(self, problems: Problems):
        sessions = 0
        for rec in read_records(self.path, problems):
            if "format" in rec:
                sessions += 1
                if sessions > 1:  # appended session: nothing carries over from the last one
                    yield None
            elif "event" in rec:
                if rec["event"] == "reopened":
                    yield rec["t"], rec.get("port"), None
            else:
                yield rec["t"], rec.get("port"), rec["bytes"]


def open_recording(path, header: dict, config) -> Source:
    """Called by the log reader for a header with ``"format": "rosam-recording"``."""
    path = Path(path)
    fmt = header.get("device_format")
    if fmt not in FORMATS and fmt != AUTO:
        raise SourceError(f"{path}: recording of unknown device format {fmt!r}")
    base = getattr(config, "live", None) or LiveConfig()
    return RecordingSource(path, header, live_config_from_header(header, base))


class CaptureSource(DeviceFileSource):
    """A raw byte capture: the k-th record that carried ranges is stamped k / rate. Every tag's
    ranges, each naming its tag (``?tag=ID``: that tag's alone); a capture of several tags says
    so in ``meta.robots``."""

    def pieces(self) -> list[bytes]:
        data = self.data
        if looks_binary(data[:4096]):
            return [data[i:i + BINARY_PIECE] for i in range(0, len(data), BINARY_PIECE)]
        return data.splitlines(keepends=True)

    def _events(self, dec: StreamDecoder, problems: Problems):
        parser = dec.parsers[UWB]
        for piece in self.pieces():
            # Stamped before the piece is read: its record is the next one.
            yield from dec.decode(parser.range_records / self.live.capture_rate_hz, UWB, piece)
        yield from dec.finish()

    @property
    def data(self) -> bytes:
        try:
            return self.path.read_bytes()
        except OSError as e:
            raise SourceError(f"cannot read capture {self.path}: {e.strerror}") from None


def looks_binary(head: bytes) -> bool:
    text = sum(32 <= b < 127 or b in (9, 10, 13, 27) for b in head)
    return bool(head) and text < 0.95 * len(head)


CAPTURE_OPTIONS = {"format": str, "tag": str, "rate": float, "tag_height": float}


def open_capture(arg, options, config) -> Source:
    path = Path(arg)
    if not path.is_file():
        raise SourceError(f"capture file not found: {path}")
    unknown = sorted(set(options) - set(CAPTURE_OPTIONS))
    if unknown:
        raise SourceError(f"unknown capture option '{unknown[0]}'; known: {', '.join(CAPTURE_OPTIONS)}")
    fmt = options.get("format", AUTO)
    if fmt not in FORMATS and fmt != AUTO:
        raise SourceError(f"unknown device format '{fmt}'; known: auto, {', '.join(FORMATS)}")
    live = getattr(config, "live", None) or LiveConfig()
    try:
        changes = {k: CAPTURE_OPTIONS[k](v) for k, v in options.items() if k != "format"}
    except ValueError as e:
        raise SourceError(f"capture option: {e}") from None
    if "rate" in changes:
        changes["capture_rate_hz"] = changes.pop("rate")
        if not changes["capture_rate_hz"] > 0:
            raise SourceError("capture option rate must be positive (records per second)")
    live = dataclasses.replace(live, **changes)
    problem = live_knob_problem(live, changes)
    if problem:
        raise SourceError(problem)
    src = CaptureSource(path, SourceMeta(name=f"capture:{path.name}", finite=True), fmt, live)
    say = _say(f"capture {path.name}")
    if fmt == AUTO:
        src.device_format = _detect(src, live)
        say(f"device format {src.device_format} found")
    src.meta.description = f"raw device capture ({src.device_format})"
    notes: list[str] = []
    dec = src.scan(notes.append)
    if dec.silence.ranges == 0:
        raise SourceError(f"capture {path}: no range read as {src.device_format} from {len(src.data)} bytes; "
                          f"it begins {src.data[:120]!r}")
    for msg in notes:
        say(msg)
    src.meta.known_anchors = dec.anchors_at_start or []
    if dec.tags.wanted is None and len(dec.tags.seen) > 1:  # several tags kept: a multi-robot source (one tag stays a one-robot one)
        src.meta.robots = list(dec.tags.seen)
        say(f"{len(dec.tags.seen)} tags: {', '.join(dec.tags.seen)} (?tag=ID keeps one)")
    return src


def _detect(src: CaptureSource, live: LiveConfig) -> str:
    """The capture's format from its first 64 kB (a capture is read with one format)."""
    from rosam.live.formats.sniff import best_format
    head, size = [], 0
    for piece in src.pieces():
        head.append((0.0, piece))
        size += len(piece)
        if size > 65536:
            break
    fmt = best_format(head, live, final=True)
    if fmt is None:
        raise SourceError(f"capture {src.path}: no known device format found (tried {', '.join(FORMATS)}); "
                          f"it begins {src.data[:120]!r}")
    return fmt


def replay_batches(source):
    """A recording's events in the batches the live loop saw: one per arrival stamp."""
    from rosam.live.loop import by_stamp
    return by_stamp(list(source))


def replay_poses(recording_path, config, names: list[str]) -> list[dict]:
    """The poses a live run printed, recomputed from its recording."""
    from rosam.live.loop import EstimatorBank
    header = json.loads(Path(recording_path).read_text(encoding="latin-1").split("\n", 1)[0])
    src = open_recording(recording_path, header, config)
    bank = EstimatorBank(names, config, src.problems, start_pose=src.meta.start_pose)
    bank.start(src.meta.known_anchors, src.lead, src.meta.robots or None)
    for b in replay_batches(src):
        bank.feed(b)
    return bank.poses
