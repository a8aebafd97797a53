"""`csv`: the seed's driver lines, ``id,range`` (metres), or ``t,id,range`` when the device
stamps them. The device stamp is checked but not used: every event is stamped on arrival so
that UWB and odometry share one clock (rosam.live.clock)."""
from __future__ import annotations

import re

from rosam.core.events import RangeEvent

from .base import DW3000_SPAN_M, LineParser, finite_float

_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,32}$")


class CsvParser(LineParser):
    name = "csv"
    # No device is named: the seed's driver and ESP32 examples print what their radio (a
    # DW1000 or DW3000) measured, so the longer of the two spans bounds them.
    max_range_m = DW3000_SPAN_M

    def parse_line(self, line: str, t: float):
        parts = [p.strip() for p in line.split(",")]
        if len(parts) == 3:
            try:
                finite_float(parts[0])  # t,id,range: the device stamp must be a number ...
            except ValueError:
                self.broken(line, "device time is not a number")
                return None
            parts = parts[1:]  # ... but the event is stamped on arrival (one clock)
        if len(parts) != 2 or not _ID.match(parts[0]):
            self.unknown(line)
            return None
        r = self.range_value(line, parts[1])
        if r is None:
            return None
        return [RangeEvent(t, parts[0], r)]


def encode(t: float, ranges: dict[str, float], **_) -> bytes:
    """One ``id,range`` line per range (what the seed's device sends)."""
    return b"".join(f"{a},{r:.3f}\n".encode() for a, r in ranges.items())
