"""`trek1000`: Decawave TREK1000/EVK1000 (DecaRangeRTLS) `mc` lines, tag-to-anchor ranges:

    mc 0f 00000663 000005a3 00000512 000004cb 095f c1 00024c24 a0:0

MID MASK RANGE0..RANGE3 NRANGES RSEQ DEBUG aT:A (TREK1000 User Manual, 8.1.1 "Range Report
Format"): mask (hex, bit i = range i valid), the ranges in millimetres as 32-bit hex, the
number of ranges (hex), a sequence number, a debug word, then the reporter (`a` anchor, `t`
tag), the tag number and the anchor number. Builds differ around that core, and each is read:
a 1-digit debug field, 8 ranges (the 8-anchor build, mask up to ff) and RX power after the
reporter. The one RX-power build whose source was found (a TREK1000-format firmware for
DW1000/DW3000 boards, MAX_AHCHOR_NUMBER 4 or 8, found through the code search) prints
`mc %02x <4 or 8 x %08x> %04x %02x %08x %c%d:%d %04x`: the RX power as 4 hex digits of
-(dBm x 100) (`1fbd` = -81.25 dBm), kept on each range of the report. In that build the first
field is an SOS flag, not the mask (`sos` in its sprintf), and an anchor without a range is -1
(`ffffffff`, its reset value): there a range is valid unless it is negative. Decimal RX power
figures (one for the report or one per range, `dBm` or not; always negative) are also read:
they are the first pass's reading, not found in any source. Anchors are the range indices ("0".."7"); the
tag number goes into the event's ``tag``, so several tags on one stream stay apart. `ma`
(anchor-anchor) and `mr` (raw, not bias-corrected) lines are ignored, not errors; a range the
device marks with its error value (a negative int32) is counted.
"""
from __future__ import annotations

import re

from rosam.core.events import RangeEvent, Signal

from .base import DW1000_SPAN_M, LineParser

_HEX8 = re.compile(r"^[0-9a-fA-F]{8}$")
_WHO = re.compile(r"^([at])(\d+):(\d+)$")
_TAIL = re.compile(r"^[0-9a-fA-F]{4}$"), re.compile(r"^[0-9a-fA-F]{2}$"), re.compile(r"^[0-9a-fA-F]{1,8}$")
_RX_POWER = re.compile(r"^(-\d+(?:\.\d+)?)(?:dBm)?$")  # dBm, so always negative
_RX_POWER_HEX = re.compile(r"^[0-9a-fA-F]{4}$")  # %04x of -(dBm x 100)
NO_RANGE = 0xFFFFFFFF  # -1: the RX-power build's "no range from this anchor"


class Trek1000Parser(LineParser):
    name = "trek1000"
    max_range_m = DW1000_SPAN_M

    def parse_line(self, line: str, t: float):
        if line.startswith(("ma ", "mr ")):
            return []  # anchor-anchor and raw ranges: not robot ranges, not errors either
        f = line.split()
        if not f or f[0] != "mc":
            self.unknown(line)
            return None
        parsed = self._fields(f)
        if parsed is None:
            self.broken(line, "malformed mc line")
            return None
        mask, mm, tag, rx, sos_build = parsed
        events = []
        for i, v in enumerate(mm):
            if sos_build and v == NO_RANGE:
                continue  # this anchor gave no range in this round
            if mask >> i & 1 and v >= 0x80000000:  # a negative int32: the device's own error value
                self.note("trek1000: range error value", f"trek1000: anchor {i} reported error {v - (1 << 32)}")
            elif mask >> i & 1:
                power = rx[0] if len(rx) == 1 else rx[i] if rx else None
                events.append(RangeEvent(t, str(i), v / 1000.0, robot=tag, signal=Signal.of(rx_dbm=power)))
        return events

    @staticmethod
    def _fields(f: list[str]):
        if len(f) < 2 or not re.fullmatch(r"[0-9a-fA-F]{2}", f[1]):
            return None
        n = 0
        while 2 + n < len(f) and n < 8 and _HEX8.match(f[2 + n]):
            n += 1
        if n not in (4, 8):
            return None
        rest = f[2 + n:]
        if len(rest) < 4 or not all(p.match(v) for p, v in zip(_TAIL, rest[:3])):
            return None
        whos = [m for m in map(_WHO.match, rest[3:]) if m]
        # RX powers, a unit written apart ("-81.25 dBm") joined to its figure
        others = " ".join(v for v in rest[3:] if not _WHO.match(v)).replace(" dBm", "dBm").split()
        mm = [int(v, 16) for v in f[2:2 + n]]
        if len(whos) != 1:
            return None  # exactly one reporter field
        if len(others) == 1 and _RX_POWER_HEX.match(others[0]) and rest[3] == whos[0].group(0):
            # the RX-power build: the power right after the reporter; the first field is SOS
            return (1 << n) - 1, mm, whos[0].group(2), [-int(others[0], 16) / 100.0], True
        powers = [_RX_POWER.match(v) for v in others]
        if len(others) not in (0, 1, n) or not all(powers):
            return None  # no RX power, one, or one per range
        rx = [float(m.group(1)) for m in powers]
        return int(f[1], 16), mm, whos[0].group(2), rx, False


def encode(t: float, ranges: dict[str, float], seq: int = 0, tag_id: str = "0", **_) -> bytes:
    """``ranges`` keyed by anchor index "0".."3", measured by tag number ``tag_id``."""
    mask, mm = 0, [0, 0, 0, 0]
    for a, r in ranges.items():
        i = int(a)
        mask |= 1 << i
        mm[i] = max(0, int(round(r * 1000)))
    fields = " ".join(f"{v:08x}" for v in mm)
    return f"mc {mask:02x} {fields} {seq & 0xFFFF:04x} {seq & 0xFF:02x} {int(t * 1000) & 0xFFFFFFFF:08x} a{tag_id}:0\r\n".encode()
