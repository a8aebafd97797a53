"""`trek1000`: Decawave TREK1000/EVK1000 `mc` lines (tag-to-anchor ranges):

    mc 0f 00000663 000005a3 00000512 000004cb 095b c1 00024bed a0:0

mask (hex, bit i = range i valid), four ranges in millimetres as 32-bit hex, the number of
ranges (hex), a sequence number, a debug word, then ``t|a<tag>:<anchor>``. Anchors are the
indices 0-3 (ids "0".."3"). `ma` (anchor-anchor) and `mr` (raw) lines are ignored.
"""
from __future__ import annotations

import re

from rosam.core.events import RangeEvent

from .base import LineParser

_MC = re.compile(r"^mc ([0-9a-fA-F]{2}) ([0-9a-fA-F]{8}) ([0-9a-fA-F]{8}) ([0-9a-fA-F]{8}) ([0-9a-fA-F]{8})"
                 r" ([0-9a-fA-F]{4}) ([0-9a-fA-F]{2}) ([0-9a-fA-F]{8}) [at]\d+:\d+$")


class Trek1000Parser(LineParser):
    name = "trek1000"

    def parse_line(self, line: str, t: float):
        if line.startswith(("ma ", "mr ")):
            return []  # anchor-anchor and raw ranges: not robot ranges, not errors either
        m = _MC.match(line)
        if not m:
            if line.startswith("mc"):
                self.broken(line, "malformed mc line")
            else:
                self.unknown(line)
            return None
        mask = int(m.group(1), 16)
        events = []
        for i in range(4):
            if mask >> i & 1:
                mm = int(m.group(2 + i), 16)
                if mm >= 0x80000000:
                    continue  # a negative int32: the device's own error value
                events.append(RangeEvent(t, str(i), mm / 1000.0))
        return events


def encode(t: float, ranges: dict[str, float], seq: int = 0, **_) -> bytes:
    """``ranges`` keyed by anchor index "0".."3"."""
    mask, mm = 0, [0, 0, 0, 0]
    for a, r in ranges.items():
        i = int(a)
        mask |= 1 << i
        mm[i] = max(0, int(round(r * 1000)))
    fields = " ".join(f"{v:08x}" for v in mm)
    return f"mc {mask:02x} {fields} {seq & 0xFFFF:04x} {seq & 0xFF:02x} {int(t * 1000) & 0xFFFFFFFF:08x} a0:0\r\n".encode()
