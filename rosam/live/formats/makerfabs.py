"""`makerfabs`: Makerfabs ESP32 UWB boards running the DW1000 Arduino library's tag example:

    from: 1786	 Range: 1.23 m	 RX power: -80.50 dBm

the anchor's short address (printed in hex) and the range in metres. The sketch prints other
lines too (``device added``, ``delete inactive device``): those are ignored, not counted as
broken. A line that starts with ``from:`` but does not parse is broken.
"""
from __future__ import annotations

import re

from rosam.core.events import RangeEvent

from .base import LineParser

_RANGE = re.compile(r"^from:\s*([0-9A-Fa-f]{1,4})\s+Range:\s*(\S+)\s*m\b")


class MakerfabsParser(LineParser):
    name = "makerfabs"

    def parse_line(self, line: str, t: float):
        if not line.startswith("from:"):
            return []  # informational output of the sketch
        m = _RANGE.match(line)
        if not m:
            self.broken(line, "malformed range line")
            return None
        r = self.range_value(line, m.group(2))
        if r is None:
            return None
        return [RangeEvent(t, m.group(1).upper(), r)]


def encode(t: float, ranges: dict[str, float], **_) -> bytes:
    return b"".join(f"from: {a}\t Range: {r:.2f} m\t RX power: -80.50 dBm\r\n".encode()
                    for a, r in ranges.items())
