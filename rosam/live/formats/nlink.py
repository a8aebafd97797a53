"""`nlink`: Nooploop LinkTrack binary Tag_Frame0, 128 bytes per frame:

    0: 0x55 0x01 header, 2: id, 3: role, 4: pos xyz (3 x int24, mm), 13: vel xyz (3 x int24),
    22: dis_arr (8 x int24 little-endian, mm; anchor index 0-7), ... 127: checksum =
    sum of bytes 0-126 mod 256.

Framing resynchronises on the header after a bad checksum, so a lost byte costs one frame.
A distance of 0 means "no range to that anchor" in this frame. Anchor ids are "0".."7".
"""
from __future__ import annotations

import struct

from rosam.core.events import RangeEvent

from .base import Parser

FRAME_LEN = 128
HEADER = b"\x55\x01"
DIS_OFFSET = 22
N_ANCHORS = 8


def _int24(b: bytes, i: int) -> int:
    v = b[i] | b[i + 1] << 8 | b[i + 2] << 16
    return v - (1 << 24) if v & 0x800000 else v


class NlinkParser(Parser):
    name = "nlink"
    binary = True

    def feed(self, data: bytes, t: float):
        self._buf += data
        out = []
        while True:
            i = self._buf.find(HEADER)
            if i < 0:
                # keep a possible first header byte at the very end
                dropped = len(self._buf) - (1 if self._buf.endswith(HEADER[:1]) else 0)
                self._skip(dropped)
                break
            self._skip(i)
            if len(self._buf) < FRAME_LEN:
                break
            frame = bytes(self._buf[:FRAME_LEN])
            if sum(frame[:-1]) & 0xFF != frame[-1]:
                self.problems.add("nlink: bad checksum", "nlink: dropped a frame with a bad checksum")
                del self._buf[:1]  # resync: the next header may start inside this "frame"
                continue
            del self._buf[:FRAME_LEN]
            self.records_ok += 1
            out += self._safe(self._frame, frame, t)
        return out

    def _skip(self, n: int) -> None:
        if n > 0:
            self.problems.add("nlink: garbage bytes", f"nlink: skipped {n} bytes before a frame header")
            del self._buf[:n]

    def _frame(self, frame: bytes, t: float):
        out = []
        for k in range(N_ANCHORS):
            mm = _int24(frame, DIS_OFFSET + 3 * k)
            if mm > 0:
                out.append(RangeEvent(t, str(k), mm / 1000.0))
        return out


def encode(t: float, ranges: dict[str, float], tag: tuple[float, float, float] | None = None, **_) -> bytes:
    """One Tag_Frame0 with ``ranges`` keyed by anchor index "0".."7"."""
    f = bytearray(FRAME_LEN)
    f[0:2] = HEADER
    f[3] = 2  # role: tag
    if tag:
        for j, v in enumerate(tag):
            f[4 + 3 * j: 7 + 3 * j] = (int(round(v * 1000)) & 0xFFFFFF).to_bytes(3, "little")
    for a, r in ranges.items():
        k = int(a)
        f[DIS_OFFSET + 3 * k: DIS_OFFSET + 3 * k + 3] = (max(0, int(round(r * 1000))) & 0x7FFFFF).to_bytes(3, "little")
    struct.pack_into("<I", f, 108, int(t * 1000) & 0xFFFFFFFF)  # local_time, ms
    f[127] = sum(f[:127]) & 0xFF
    return bytes(f)
