"""`dwm3001`: Qorvo DWM3001CDK (DW3000, the current Qorvo kit), both firmwares it ships with.

The CLI firmware (`INITF`/`RESPF`, FiRa two-way ranging) prints a notification per ranging
round, over several lines or on one (the SDK's fira_app.c, fira_session_info_ntf_twr_cb):

    SESSION_INFO_NTF: {session_handle=1, sequence_number=5, block_index=5, n_measurements=2
     [mac_address=0x0001, status="SUCCESS", distance[cm]=152];
     [mac_address=0x0002, status="RX_TIMEOUT"]}

one ``[...]`` block per measured device: its short MAC address (the anchor id, 4 hex digits
as printed), a status, and only when the status is SUCCESS the distance in centimetres and,
as the firmware and antennas allow, angle fields (not used), an ``nlos`` verdict and an RSSI
(kept as the range's signal). The QANI firmware prints JSON blocks, on one line or several:

    {"Block":941, "results":[{"Addr":"0x0001","Status":"Ok","D_cm":39,"LPDoA_deg":0.00,...}]}

Only a measurement whose status is a success (``SUCCESS``, ``Ok``) is a range; any other
status (``RX_TIMEOUT``, ``Err`` ...) is a real report that measured nothing: counted, not a
range. A notification whose measurement count does not match its blocks, one cut off by the
next, or a block that is not JSON is broken, counted.
"""
from __future__ import annotations

import json
import re

from rosam.core.events import RangeEvent, Signal

from .base import DW3000_SPAN_M, LineParser, finite_float

NTF = "SESSION_INFO_NTF:"
MAX_BLOCK_LINES = 40  # a round lists at most a few dozen devices; longer is a lost closing brace
_HEADER = re.compile(r"^SESSION_INFO_NTF:\s*\{(.*)$")
_MEASUREMENT = re.compile(r"\[([^\[\]]*)\]")
_PAIR = re.compile(r'\s*([A-Za-z_]\w*)\s*=\s*("[^"]*"|[^,\]]*)\s*(?:,|$)')
_MAC = re.compile(r"^0x([0-9A-Fa-f]{1,4})$")
_OK = ("SUCCESS", "Ok", "OK")
_UNIT = re.compile(r"\[(\w+)\]\s*=")  # distance[cm]= -> distance_cm=: a unit is not a measurement block


class Dwm3001Parser(LineParser):
    name = "dwm3001"
    max_range_m = DW3000_SPAN_M

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._block: list[str] = []  # the lines of a notification or JSON block still open
        self._kind = ""

    def reset(self) -> None:
        super().reset()
        self._block, self._kind = [], ""

    def parse_line(self, line: str, t: float):
        # Smart quotes appear when a notification went through a forum or a word processor.
        line = line.replace("\u201c", '"').replace("\u201d", '"')
        starts = "ntf" if line.startswith(NTF) else "json" if line.startswith("{") else ""
        if self._block and (starts == "ntf" or line.startswith('{"Block"')):
            self.broken(" ".join(self._block), "notification cut off by the next one")
            self._block = []
        if starts and not self._block:
            self._block, self._kind = [line], starts
        elif self._block:
            self._block.append(line)
        else:
            self.unknown(line)  # banners, FiRa session parameters, SESSION_STATUS_NTF, "ok"
            return None
        text = _UNIT.sub(r"_\1=", " ".join(self._block))
        if not _closed(text):
            if len(self._block) > MAX_BLOCK_LINES:
                self.broken(text, "notification never closed")
                self._block = []
                return None
            return []  # more lines to come
        self._block = []
        return self._notification(text, t) if self._kind == "ntf" else self._qani(text, t)

    def _notification(self, text: str, t: float):
        head = _HEADER.match(text)
        fields = dict(_pairs(head.group(1).split("[", 1)[0])) if head else {}
        try:
            n = int(fields["n_measurements"])
        except (KeyError, ValueError):
            self.broken(text, "SESSION_INFO_NTF without a measurement count")
            return None
        blocks = _MEASUREMENT.findall(text)
        if len(blocks) != n:
            self.broken(text, f"SESSION_INFO_NTF announces {n} measurements and has {len(blocks)}")
            return None
        out = []
        for b in blocks:
            d = dict(_pairs(b))
            e = self._measurement(text, t, d.get("mac_address", ""), d.get("status", "").strip('"'),
                                  d.get("distance_cm"), d)
            if e is None:
                return None
            out += e
        return out

    def _qani(self, text: str, t: float):
        try:
            d = json.loads(text)
            results = d["results"]
            if not isinstance(d.get("Block"), int) or not isinstance(results, list):
                raise ValueError("expected a Block number and a results list")
        except (ValueError, KeyError, TypeError) as e:
            self.broken(text, f"malformed QANI block ({e})")
            return None
        out = []
        for r in results:
            if not isinstance(r, dict):
                self.broken(text, "a QANI result that is not an object")
                return None
            cm = r.get("D_cm")
            e = self._measurement(text, t, str(r.get("Addr", "")), str(r.get("Status", "")),
                                  None if cm is None else str(cm), {})
            if e is None:
                return None
            out += e
        return out

    def _measurement(self, text: str, t: float, mac: str, status: str, cm, fields: dict):
        """[] for a reported failure (counted), [event] for a range, None: broken (counted)."""
        m = _MAC.match(mac.strip())
        if not m:
            self.broken(text, f"measurement without a device address ({mac[:20]!r})")
            return None
        anchor = m.group(1).upper().zfill(4)
        if status not in _OK:
            self.note("dwm3001: measurement failed", f"dwm3001: no range to {anchor}: status {status[:24]!r}")
            return []
        try:
            r = finite_float(cm) / 100.0
        except (TypeError, ValueError):
            self.broken(text, f"successful measurement of {anchor} without a distance")
            return None
        r = self.near_range(r, anchor)
        return [] if r is None else [RangeEvent(t, anchor, r, signal=_signal(fields))]


def _closed(text: str) -> bool:
    """Every brace and bracket opened has closed (the values hold none of them)."""
    return text.count("{") == text.count("}") and text.count("[") == text.count("]")


def _pairs(text: str):
    for m in _PAIR.finditer(text):
        yield m.group(1), m.group(2).strip()


def _signal(fields: dict) -> Signal | None:
    rssi = next((v for k, v in fields.items() if "rssi" in k.lower()), None)
    nlos = fields.get("nlos")
    try:
        rx = None if rssi is None else finite_float(rssi)
    except ValueError:
        rx = None  # an unreadable signal figure costs the signal, not the range
    return Signal.of(rx_dbm=rx, nlos=None if nlos not in ("0", "1") else nlos == "1")


def encode(t: float, ranges: dict[str, float], seq: int = 0, **_) -> bytes:
    """One one-line SESSION_INFO_NTF of a round; ``ranges`` keyed by 4-hex-digit MAC address
    (whole centimetres, as the firmware prints them)."""
    blocks = ";".join(f'[mac_address=0x{a}, status="SUCCESS", distance[cm]={max(0, round(r * 100))}]'
                      for a, r in ranges.items())
    return (f"SESSION_INFO_NTF: {{session_handle=1, sequence_number={seq}, block_index={seq}, "
            f"n_measurements={len(ranges)} {blocks}}}\r\n").encode()
