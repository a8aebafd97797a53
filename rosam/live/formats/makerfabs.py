"""`makerfabs`: Makerfabs ESP32 UWB boards and the examples people run on them:

    from: 1786	 Range: 1.23 m	 RX power: -80.50 dBm   DW1000 (arduino-dw1000 DW1000Ranging tag example)
    DIST: 1.23 m                                     DW3000 (Decawave/Qorvo ex_06a SS-TWR initiator)

For DW1000 lines the anchor is its short address (printed in hex); the DW3000 example ranges to
one responder and names none, so its anchor is "0". DW1000Ranging prints negative ranges close
to an anchor (antenna delay exceeds the time of flight): such a range is clamped to 0 and
counted, not a broken line. Other sketch output (``device added``, ``delete inactive device``)
is ignored; a line that starts like a range line but does not parse is broken.
"""
from __future__ import annotations

import re

from rosam.core.events import RangeEvent

from .base import LineParser, finite_float

_RANGE = re.compile(r"^from:\s*([0-9A-Fa-f]{1,4})\s+Range:\s*(\S+)\s*m\b")
_DIST = re.compile(r"^DIST:\s*(\S+)\s*m\b")


class MakerfabsParser(LineParser):
    name = "makerfabs"

    def parse_line(self, line: str, t: float):
        if line.startswith("from:"):
            m = _RANGE.match(line)
            anchor = m.group(1).upper() if m else None
        elif line.startswith("DIST:"):
            m = _DIST.match(line)
            anchor = "0"
        else:
            return []  # informational output of the sketch
        if not m:
            self.broken(line, "malformed range line")
            return None
        try:
            r = finite_float(m.group(m.lastindex))
        except ValueError:
            self.broken(line, "range is not a number")
            return None
        if r < 0:
            self.note("makerfabs: negative range clamped to 0",
                              f"makerfabs: range {r} m to {anchor} (closer than the antenna delay) taken as 0")
            r = 0.0
        return [RangeEvent(t, anchor, r)]


def encode(t: float, ranges: dict[str, float], **_) -> bytes:
    return b"".join(f"from: {a}\t Range: {r:.2f} m\t RX power: -80.50 dBm\r\n".encode()
                    for a, r in ranges.items())
