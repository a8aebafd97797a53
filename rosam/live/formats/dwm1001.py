"""`dwm1001`: Qorvo/Decawave DWM1001 PANS shell `lec` output, one line per ranging round:

    DIST,4,AN0,1151,5.00,8.00,2.25,6.44,AN1,0CA8,0.00,8.00,2.25,6.50,...,POS,2.57,4.98,1.68,52

metres; anchor id = 4-hex-digit short address; x,y,z = the anchor position configured in the
network (it seeds a known-anchor prior with ``live.anchor_sigma``); the last number of each
anchor group is the 3-D range. POS (the module's own x,y,z and quality 0-100) is optional.
Ranges are projected to the plane by the height difference: sqrt(r^2 - dz^2), dz = anchor z -
tag z, the tag z from ``live.tag_height`` when set, else from POS (last seen), else 0.
"""
from __future__ import annotations

import math
import re

from rosam.core.events import RangeEvent
from rosam.core.source import KnownAnchor

from .base import LineParser, finite_float

_HEX4 = re.compile(r"^[0-9A-Fa-f]{4}$")


class Dwm1001Parser(LineParser):
    name = "dwm1001"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.tag_z: float | None = None  # from the last POS field

    def parse_line(self, line: str, t: float):
        f = [p.strip() for p in line.split(",")]
        if f[0] != "DIST":
            # The shell prompt, echo of commands, "dwm> " etc.: not ranges.
            self.unknown(line)
            return None
        try:
            n = int(f[1])
            groups, pos = self._split(f[2:], n)
        except (ValueError, IndexError) as e:
            self.broken(line, f"malformed DIST line ({e})")
            return None
        if pos is not None:
            self.tag_z = pos[2]
        tag_z = self.config.tag_height if self.config.tag_height is not None else (self.tag_z or 0.0)
        events = []
        for aid, x, y, z, r in groups:
            self._announce(aid, x, y)
            dz = z - tag_z
            if r < 0 or r * r < dz * dz:
                self.problems.add("dwm1001: range below height difference",
                                  f"dwm1001: range {r} m to {aid} is shorter than the height difference {dz:.2f} m")
                continue
            events.append(RangeEvent(t, aid, math.sqrt(r * r - dz * dz)))
        return events

    @staticmethod
    def _split(f: list[str], n: int):
        if not 0 <= n <= 32:
            raise ValueError(f"anchor count {n}")
        groups = []
        for i in range(n):
            g = f[6 * i: 6 * i + 6]
            if len(g) != 6 or g[0] != f"AN{i}" or not _HEX4.match(g[1]):
                raise ValueError(f"anchor group {i}")
            groups.append((g[1].upper(), *(finite_float(v) for v in g[2:6])))
        rest = f[6 * n:]
        pos = None
        if rest:
            if rest[0] != "POS" or len(rest) != 5:
                raise ValueError("trailing fields")
            pos = tuple(finite_float(v) for v in rest[1:4])
        return groups, pos

    def _announce(self, aid: str, x: float, y: float) -> None:
        if aid not in self.known_anchors:
            self.known_anchors[aid] = KnownAnchor(aid, x, y, self.config.anchor_sigma)


def encode(t: float, ranges: dict[str, float], anchors: dict[str, tuple[float, float, float]],
           tag: tuple[float, float, float] | None = None, **_) -> bytes:
    """One DIST line; ``ranges`` are planar, turned back to 3-D with the anchors' z and the
    tag z (``tag`` = true x, y, z; also written as POS with quality 90)."""
    tz = tag[2] if tag else 0.0
    parts = [f"DIST,{len(ranges)}"]
    for i, (a, r) in enumerate(ranges.items()):
        x, y, z = anchors[a]
        parts.append(f"AN{i},{a},{x:.2f},{y:.2f},{z:.2f},{math.sqrt(r * r + (z - tz) ** 2):.3f}")
    if tag:
        parts.append(f"POS,{tag[0]:.2f},{tag[1]:.2f},{tag[2]:.2f},90")
    return (",".join(parts) + "\r\n").encode()
