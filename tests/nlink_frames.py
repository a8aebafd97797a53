"""NLink frames composed byte by byte, for the tests of the LinkTrack parser (one copy of each layout)."""
from __future__ import annotations

import struct


def int24(v: int) -> bytes:
    """NLink's signed 24-bit little-endian integer."""
    return (v & 0xFFFFFF).to_bytes(3, "little")


def v12_anchor_frame(slots, tail: int = 0xEE, reserved: int = 0x7E) -> bytes:
    """An Anchor_Frame0 in the NLink V1.2 layout: slots of (tag id, [(anchor id, mm)] x 4), each
    slot's byte 1 reserved (0); ``reserved`` is the frame's byte 894 (the vendor's frame: 0x7e)."""
    f = bytearray(896)
    f[0:2] = b"\x55\x00"
    for s in range(30):
        f[2 + 27 * s] = 0xFF
    for s, (tag, groups) in enumerate(slots):
        o = 2 + 27 * s
        f[o], f[o + 1] = tag, 0  # id, reserved
        f[o + 2:o + 11] = int24(1500) + int24(-2500) + int24(800)  # pos, mm
        for g, (a, mm) in enumerate(groups):
            f[o + 11 + 4 * g] = a
            f[o + 12 + 4 * g:o + 15 + 4 * g] = int24(mm)
    struct.pack_into("<HI", f, 887, 4938, 77180)  # voltage mV, system time ms
    f[893], f[894], f[895] = 1, reserved, tail  # anchor id, reserved, tail
    return bytes(f)
