"""`dwm1001-tlv`: DWM1001 UART API (TLV, binary) responses to `dwm_loc_get` (request 0x0C 0x00),
what a host that polls the module (instead of its shell) logs. DWM1001 Firmware API Guide,
dwm_loc_get; integers little-endian, positions 13 bytes (x, y, z int32 mm, quality uint8), as
the vendor's generic API information page gives them:

    40 01 <err>                                   status, 0 = ok
    41 0D <x:4> <y:4> <z:4> <qf:1>                the tag's own position
    49 <len> <cnt> (<addr:2> <dist:4 mm> <dq:1> <x:4> <y:4> <z:4> <qf:1>) x cnt    tag node
    48 <len> <cnt> (<addr:8> <dist:4 mm> <dq:1>) x cnt                            anchor node (skipped)

so len = 1 + 20 cnt (0x49) or 1 + 13 cnt (0x48): the lengths are checked, which is what finds
the frames in a byte stream. Anchor ids are the 16-bit UWB address as 4 hex digits (as the
shell prints them); anchor positions and the tag height are used as for `lec` lines (the
same code: this parser is the shell parser with a binary front end).
"""
from __future__ import annotations

import struct

from .dwm1001 import Dwm1001Parser

STATUS = b"\x40\x01"
MAX_ANCHORS = 15  # the module ranges to at most 4 (tag) or 15 (anchor); more is garbage


class Dwm1001TlvParser(Dwm1001Parser):
    name = "dwm1001-tlv"
    binary = True

    def feed(self, data: bytes, t: float):
        self._buf += data
        out = []
        while True:
            i = self._buf.find(STATUS)
            if i < 0:
                del self._buf[:max(0, len(self._buf) - 1)]  # keep a possible first status byte
                break
            del self._buf[:i]
            n = self._response_length()
            if n is None:
                break
            if n == 0:
                del self._buf[:1]
                continue
            resp = bytes(self._buf[:n])
            del self._buf[:n]
            self.records_ok += 1
            out += self._safe(self._response, resp, t)
        return out

    def _response_length(self) -> int | None:
        """Length of the response at the buffer's start; 0 if it is not one; None: need more."""
        b = self._buf
        if len(b) < 3:
            return None
        if b[2] != 0:
            self.note("dwm1001-tlv: error response", f"dwm1001-tlv: the module answered error {b[2]}")
            return 3  # a status alone: nothing follows an error
        at = 3
        if len(b) < at + 2:
            return None
        if b[at] == 0x41:
            if b[at + 1] != 13:
                return 0
            at += 15
            if len(b) < at + 2:
                return None
        if b[at] not in (0x48, 0x49):
            return at if at > 3 else 0  # a position without distances is still a response
        size = 20 if b[at] == 0x49 else 13
        length = b[at + 1]
        if len(b) < at + 3:
            return None
        cnt = b[at + 2]
        if cnt > MAX_ANCHORS or length != 1 + size * cnt:
            return 0
        end = at + 2 + length
        return end if len(b) >= end else None

    def _response(self, resp: bytes, t: float):
        if resp[2] != 0:
            return []
        at, pos = 3, None
        if len(resp) > at and resp[at] == 0x41:
            x, y, z, q = struct.unpack_from("<iiiB", resp, at + 2)
            if q > 0:  # quality 0: the module has no position yet
                pos = (x / 1000.0, y / 1000.0, z / 1000.0)
            at += 15
        if len(resp) <= at:
            return []
        groups = []
        if resp[at] == 0x49:
            for k in range(resp[at + 2]):
                o = at + 3 + 20 * k
                addr, dist, dq, x, y, z, _q = struct.unpack_from("<HIBiiiB", resp, o)
                groups.append((f"{addr:04X}", x / 1000.0, y / 1000.0, z / 1000.0, dist / 1000.0, dq))
        else:  # an anchor node's distances are to tags: not the robot's ranges to anchors
            self.note("dwm1001-tlv: anchor node response",
                      "dwm1001-tlv: skipped distances reported by an anchor node (poll the tag)")
            return []
        return self._ranges(groups, pos, t)


def encode(t: float, ranges: dict[str, float], anchors: dict[str, tuple[float, float, float]],
           tag: tuple[float, float, float] | None = None, **_) -> bytes:
    """One dwm_loc_get response of a tag node; ``ranges`` planar, made 3-D as in `lec`."""
    import math
    tx, ty, tz = tag if tag else (0.0, 0.0, 0.0)
    out = bytearray(b"\x40\x01\x00\x41\x0d") + struct.pack("<iiiB", *(round(v * 1000) for v in (tx, ty, tz)), 90)
    body = bytearray([len(ranges)])
    for a, r in ranges.items():
        x, y, z = anchors[a]
        d = math.sqrt(r * r + (z - tz) ** 2)
        body += struct.pack("<HIBiiiB", int(a, 16), round(d * 1000), 100, round(x * 1000), round(y * 1000),
                            round(z * 1000), 100)
    return bytes(out + bytes([0x49, len(body)]) + body)
