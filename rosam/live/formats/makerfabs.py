"""`makerfabs`: Makerfabs ESP32 UWB boards and the examples people run on them:

    from: 1786	 Range: 1.23 m	 RX power: -80.50 dBm   DW1000 (arduino-dw1000 DW1000Ranging tag example)
    DIST: 1.23 m                                     DW3000 (Decawave/Qorvo ex_06a SS-TWR initiator)
    AT+RANGE=tid:1,mask:04,seq:63,range:(0,0,30,0,0,0,0,0),rssi:(0.00,0.00,-77.93,0.00,0.00,0.00,0.00,0.00)
                                                     MaUWB DW3000 AT module, multi-anchor multi-tag
                                                     report (AT+SETRPT=1), as its ESP32 host echoes it
    {"id":1,"range":[0,53,423,0,0,0,0,0]}            the same module through Makerfabs' get_range
                                                     example, which prints each report as JSON

For DW1000 lines the anchor is its short address (printed in hex); the DW3000 example ranges to
one responder and names none, so its anchor is "0". The AT module reports, per tag (``tid`` /
``id``, kept as the event's tag), one range per anchor index 0-7 in centimetres, with a bit mask
of the valid ones and the RX power of each (kept as the range's signal); the JSON form has no
mask, and 0 there means no range. DW1000Ranging prints negative ranges close to an anchor
(antenna delay exceeds the time of flight): within the antenna delay's margin
(base.NEAR_RANGE_MARGIN_M) such a range is clamped to 0 and counted, not a broken line; a more
negative one (-95 m: no distance was measured) is dropped and counted. Other sketch output
(``device added``, ``delete inactive device``, AT command echoes and ``OK``) is ignored; a line
that starts like a range line but does not parse is broken.
"""
from __future__ import annotations

import json
import re

from rosam.core.events import RangeEvent, Signal

from .base import DW3000_SPAN_M, LineParser, finite_float

_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)"
_RANGE = re.compile(rf"^from:\s*([0-9A-Fa-f]{{1,4}})\s+Range:\s*(\S+)\s*m\b(?:\s+RX power:\s*({_NUM})\s*dBm)?")
_DIST = re.compile(r"^DIST:\s*(\S+)\s*m\b")
_AT_RANGE = re.compile(r"^AT\+RANGE=tid:(\d{1,3}),mask:([0-9A-Fa-f]{1,2}),seq:(\d+),"
                       rf"range:\(((?:{_NUM},){{7}}{_NUM})\),rssi:\(((?:{_NUM},){{7}}{_NUM})\)$")
N_ANCHORS = 8  # the AT module's anchor indices 0-7
CM = 100.0  # the AT module's ranges are whole centimetres


class MakerfabsParser(LineParser):
    name = "makerfabs"
    max_range_m = DW3000_SPAN_M  # DW1000 boards reach less; the DW3000 AT module is sold for 500 m

    def parse_line(self, line: str, t: float):
        if line.startswith("from:"):
            return self._dw1000(line, t)
        if line.startswith("DIST:"):
            m = _DIST.match(line)
            return self._one(line, t, m and m.group(1), "0", None)
        if line.startswith("AT+RANGE"):
            return self._at_range(line, t)
        if line.startswith('{"id"'):
            return self._json(line, t)
        return []  # informational output of the sketch

    def _dw1000(self, line: str, t: float):
        m = _RANGE.match(line)
        if not m:
            self.broken(line, "malformed range line")
            return None
        rx = None if m.group(3) is None else finite_float(m.group(3))
        return self._one(line, t, m.group(2), m.group(1).upper(), rx)

    def _one(self, line: str, t: float, text, anchor: str, rx_dbm):
        if text is None:
            self.broken(line, "malformed range line")
            return None
        try:
            r = finite_float(text)
        except ValueError:
            self.broken(line, "range is not a number")
            return None
        r = self.near_range(r, anchor)
        return [] if r is None else [RangeEvent(t, anchor, r, signal=Signal.of(rx_dbm=rx_dbm))]

    def _at_range(self, line: str, t: float):
        m = _AT_RANGE.match(line)
        if not m:
            self.broken(line, "malformed AT+RANGE report")
            return None
        try:
            cm = [finite_float(v) for v in m.group(4).split(",")]
            rssi = [finite_float(v) for v in m.group(5).split(",")]
        except ValueError:
            self.broken(line, "AT+RANGE value is not a number")
            return None
        mask, tag = int(m.group(2), 16), m.group(1)
        out = []
        for i in range(N_ANCHORS):
            if mask >> i & 1:
                r = self.near_range(cm[i] / CM, str(i))
                if r is not None:
                    out.append(RangeEvent(t, str(i), r, robot=tag, signal=Signal.of(rx_dbm=rssi[i] or None)))
        return out

    def _json(self, line: str, t: float):
        try:
            d = json.loads(line)
            tag, cm = d["id"], d["range"]
            if (not isinstance(tag, int) or isinstance(tag, bool) or not isinstance(cm, list)
                    or len(cm) != N_ANCHORS or not all(type(v) in (int, float) for v in cm)):
                raise ValueError("expected an integer id and 8 ranges")
            cm = [finite_float(str(v)) for v in cm]
        except (ValueError, KeyError, TypeError) as e:
            self.broken(line, f"malformed range report ({e})")
            return None
        out = []
        for i, v in enumerate(cm):
            r = self.near_range(v / CM, str(i)) if v != 0 else None  # 0: no range to that anchor
            if r is not None:
                out.append(RangeEvent(t, str(i), r, robot=str(tag)))
        return out


def encode(t: float, ranges: dict[str, float], seq: int = 0, tag_id: str | None = None, **_) -> bytes:
    """DW1000Ranging lines keyed by short address; with ``tag_id``, one AT+RANGE report of that
    tag keyed by anchor index "0".."7" (the multi-tag module)."""
    if tag_id is not None:
        cm = [0] * N_ANCHORS
        for a, r in ranges.items():
            cm[int(a)] = max(0, round(r * CM))
        mask = sum(1 << int(a) for a in ranges)
        rssi = ",".join("-80.50" if mask >> i & 1 else "0.00" for i in range(N_ANCHORS))
        return (f"AT+RANGE=tid:{tag_id},mask:{mask:02x},seq:{seq & 0xFF},range:({','.join(map(str, cm))}),"
                f"rssi:({rssi})\r\n").encode()
    return b"".join(f"from: {a}\t Range: {r:.2f} m\t RX power: -80.50 dBm\r\n".encode()
                    for a, r in ranges.items())
