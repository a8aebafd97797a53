"""What every device parser is: bytes in, events out, bad input counted, never an exception.

A parser is fed raw chunks as they arrive (``feed(data, t)``) and keeps the partial line
between chunks. Every event is stamped ``t``, the arrival time of the chunk that completed
its line (the devices send no usable timestamp; see rosam.live.clock). Unknown and broken
lines go to ``problems`` (a shared ``rosam.core.source.Problems``) and are skipped.

What is counted is one of two things, and format sniffing (rosam.live.formats.sniff) tells
them apart: ``bad`` records (broken lines, bad checksums, garbage: evidence that these bytes
are not this format, or are damaged) and ``note``s (a frame that carries no range, a range
used unprojected, a near range clamped: true facts about good records of this format).
"""
from __future__ import annotations

import math
import re

from rosam.core.events import Event
from rosam.core.source import KnownAnchor, Problems
from rosam.live.config import LiveConfig


# What a terminal program (minicom, screen, PuTTY logs) or the device's own shell puts around
# the lines: ANSI escape sequences (colours, cursor moves, "erase line"), the DWM1001 shell
# prompt, which shares a line with the first output line after a command, and the Arduino IDE
# serial monitor's "Show timestamp" prefix (``14:02:31.518 -> ``, the host's clock: not used).
_ANSI = re.compile(rb"\x1b(?:\[[0-?]*[ -/]*[@-~]|\][^\x07\x1b]*(?:\x07|\x1b\\)?|[@-Z\\-_])")
_PROMPT = re.compile(rb"^(?:\s*dwm>\s*)+")
_ARDUINO_STAMP = re.compile(rb"^\d{2}:\d{2}:\d{2}\.\d{3} -> ?")
_EOL = re.compile(rb"[\r\n]")

# A two-way-ranging module's range is the time of flight less both antennas' delays. With the
# delay calibrated for another board, or left at its default, a tag beside an anchor reads a
# little below zero: one DW1000/DW3000 time unit is 15.65 ps, 4.7 mm of range, and a delay
# off by some tens to a hundred units (the spread of calibrated values between boards) is a
# few tens of centimetres. A negative range within this margin is a near range, taken as 0
# and counted; below it the exchange measured no distance (a corrupt or mismatched exchange:
# DW1000Ranging prints -95 m then) and the range is dropped, counted.
NEAR_RANGE_MARGIN_M = 0.5

# The longest range each radio is stated to reach (line of sight): a range beyond its
# device's span is a misread field, not a distance, and is dropped, counted as a bad record.
# DW1000 datasheet: "Extended communications range up to 290 m @ 110 kbps" (DWM1001, TREK1000)
DW1000_SPAN_M = 290.0
DW3000_SPAN_M = 500.0  # Makerfabs MaUWB readme: "DW3000 with PA, max range 500M"; no DW3000 kit states more
# No LinkTrack range figure was found (searched); 500 m is an upper bound, not a vendor figure.
LINKTRACK_SPAN_M = 500.0


def strip_terminal(raw: bytes) -> bytes:
    """A line without escape sequences, shell prompts and stray control characters."""
    raw = _ANSI.sub(b"", raw)
    raw = bytes(b for b in raw if b >= 0x20 or b == 0x09)
    return _PROMPT.sub(b"", _ARDUINO_STAMP.sub(b"", raw))


class Parser:
    name = "?"
    binary = False  # binary formats are recorded as base64, text ones as text
    max_range_m = DW1000_SPAN_M  # the device's stated span (above); each format sets its own

    def __init__(self, config: LiveConfig | None = None, problems: Problems | None = None):
        self.config = config or LiveConfig()
        self.problems = problems if problems is not None else Problems()
        self.known_anchors: dict[str, KnownAnchor] = {}  # positions the device announced
        self.records_ok = 0
        self.range_records = 0  # records that carried ranges: what format sniffing counts
        self.bad_records = 0  # broken records, bad checksums, garbage runs: what counts against it
        self._buf = bytearray()

    def reset(self) -> None:
        """The device was reopened: a partial line from before the gap is dropped."""
        self._buf.clear()

    def feed(self, data: bytes, t: float) -> list[Event]:
        raise NotImplementedError

    def finish(self) -> list[Event]:
        """The stream ended: events the parser still holds (none for most formats)."""
        return []

    def bad(self, kind: str, message: str) -> None:
        """A broken or damaged record: counted, and evidence against this format when sniffing."""
        self.bad_records += 1
        self.problems.add(kind, message)

    def note(self, kind: str, message: str) -> None:
        """A fact about a good record (no ranges in it, a range passed unprojected ...): counted
        so it is never silent, but no evidence against the format."""
        self.problems.add(kind, message)

    def near_range(self, r: float, anchor: str) -> float | None:
        """``r`` if it is not negative; 0 for a near range (within ``NEAR_RANGE_MARGIN_M``
        below 0); None, counted, for one below that."""
        if r >= 0:
            return r
        if r >= -NEAR_RANGE_MARGIN_M:
            self.note(f"{self.name}: negative range clamped to 0",
                      f"{self.name}: range {r} m to {anchor} (closer than the antenna delay) taken as 0")
            return 0.0
        self.note(f"{self.name}: negative range dropped",
                  f"{self.name}: range {r} m to {anchor} is below -{NEAR_RANGE_MARGIN_M} m "
                  f"(the antenna delay's margin): not a distance, dropped")
        return None

    def _safe(self, fn, arg, t: float) -> list[Event]:
        # Belt and braces: a parser bug on some odd input is a counted broken record, not a crash.
        try:
            return self.in_span(fn(arg, t))
        except Exception as e:  # noqa: BLE001 - the promise is "never raises"
            self.bad(f"{self.name}: broken line", f"{self.name}: could not parse {bytes(arg)[:60]!r}: {e}")
            return []

    def in_span(self, events: list[Event]) -> list[Event]:
        """``events`` without ranges beyond the device's span (each counted): the one check
        every record passes, so no format hands on a range its device cannot measure."""
        out = []
        for e in events:
            r = getattr(e, "range", None)
            if r is not None and not (0.0 <= r <= self.max_range_m):
                self.bad(f"{self.name}: range beyond the device's span",
                         f"{self.name}: dropped range {r!r} m to {e.anchor}: outside 0..{self.max_range_m:g} m")
                continue
            out.append(e)
        return out


class LineParser(Parser):
    """Text devices: one record per line, ended by '\\n', '\\r\\n' or '\\r' alone (some terminal
    programs and Windows tools save CR-only line ends; the blank "line" between a CR and its LF
    is nothing)."""

    def feed(self, data: bytes, t: float) -> list[Event]:
        self._buf += data
        out: list[Event] = []
        start = 0
        while True:
            m = _EOL.search(self._buf, start)
            if m is None:
                break
            raw = bytes(self._buf[start:m.start()])
            start = m.end()
            out += self._safe(self._line, raw, t)
        del self._buf[:start]
        if len(self._buf) > self.config.max_line_bytes:
            self.bad(f"{self.name}: overlong line",
                     f"{self.name}: dropped {len(self._buf)} bytes without a line end")
            self._buf.clear()
        return out

    def _line(self, raw: bytes, t: float) -> list[Event]:
        raw = strip_terminal(raw).strip(b" \t")
        if not raw:
            return []
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            self.broken(raw, "not ASCII")
            return []
        events = self.parse_line(text, t)
        if events is not None:
            self.records_ok += 1
            self.range_records += bool(events)
            return events
        return []

    def parse_line(self, line: str, t: float) -> list[Event] | None:
        """Events of one line, or None when the line was counted as unknown/broken."""
        raise NotImplementedError

    def unknown(self, line) -> None:
        self.problems.add(f"{self.name}: unknown line", f"{self.name}: ignored line {str(line)[:80]!r}")

    def broken(self, line, why: str) -> None:
        self.bad(f"{self.name}: broken line", f"{self.name}: {why}: {str(line)[:80]!r}")

    def range_value(self, line, text: str) -> float | None:
        """The range in ``text`` (m), or None with the line counted as broken."""
        try:
            r = finite_float(text)
        except ValueError:
            self.broken(line, "range is not a number")
            return None
        if r < 0:
            self.broken(line, "negative range")
            return None
        return r


def finite_float(text: str) -> float:
    """float() that refuses NaN and infinities (ValueError), as device values never are."""
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"non-finite value {text!r}")
    return v
