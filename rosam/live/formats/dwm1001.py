"""`dwm1001`: Qorvo/Decawave DWM1001 PANS shell output, every mode a tag prints ranges in:

    lec  DIST,4,AN0,1151,5.00,8.00,2.25,6.44,AN1,0CA8,0.00,8.00,2.25,6.50,...[,POS,2.57,4.98,1.68[,52]]
    les  1151[5.00,8.00,2.25]=6.48 0CA8[0.00,8.00,2.25]=6.50 ... le_us=2576 est[2.57,1.98,1.68,100]
    accelerometer-enabled firmware (integer millimetres):
         DIST,4;[AN0,C584,160,0,-1510]=[1176,100];...;POS=[502,827,803,58];ACC=[...];UWBLOCALTIME,38439537;
    lep  POS,2.57,4.98,1.68,52   (position only: its height is noted, no range)

Anchor id = 4-hex-digit short address; x,y,z = the anchor position configured in the network:
it seeds a known-anchor prior with ``live.anchor_sigma`` unless it is (0,0,0), which is what
an anchor whose position was never set reports. Each anchor group is read on its own, so a
corrupted group (high update rates garble the UART) costs that group, counted, not the line.
The accelerometer firmware's `=[range,quality]` and the TLV API's per-distance quality are
kept as the range's signal (``Signal.quality``, 0-100). Ranges are projected to the plane by
the height difference (rosam.live.formats.height); while
the tag height is unknown the ranges wait, and ranges to anchors with no height are passed on
as measured, counted. Terminal escape codes and the `dwm> ` prompt are stripped (base).
"""
from __future__ import annotations

import math
import re

from rosam.core.events import RangeEvent, Signal
from rosam.core.source import KnownAnchor

from .base import LineParser, finite_float
from .height import TagHeight

_HEX4 = re.compile(r"^[0-9A-Fa-f]{4}$")
_NUM = r"[-+]?\d+(?:\.\d+)?"
_LES_GROUP = re.compile(rf"^([0-9A-Fa-f]{{4}})\[({_NUM}),({_NUM}),({_NUM})\]=({_NUM})$")
_LES_EST = re.compile(rf"^est\[({_NUM}),({_NUM}),({_NUM})(?:,(\d+))?\]$")
_ACC_GROUP = re.compile(r"\[AN\d+,([0-9A-Fa-f]{4}),(-?\d+),(-?\d+),(-?\d+)\]=\[(-?\d+),(\d+)\]")
_ACC_POS = re.compile(r"POS=\[(-?\d+),(-?\d+),(-?\d+)(?:,(\d+))?\]")


class Dwm1001Parser(LineParser):
    name = "dwm1001"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.height = TagHeight(self.config.tag_height)
        self._held: list[tuple] = []  # (t, anchor, range, anchor z, quality)

    def parse_line(self, line: str, t: float):
        if line.startswith("DIST,") and ";" in line:
            groups, pos = self._accel_line(line)
        elif line.startswith("DIST"):
            groups, pos = self._lec_line(line)
        elif line.startswith("POS,"):
            pos = self._numbers(line, line.split(",")[1:4])
            if pos is None:
                return None
            self.height.note_device_z(pos[2])
            return []
        elif "le_us=" in line or _LES_GROUP.match(line.split(" ", 1)[0]):
            groups, pos = self._les_line(line)
        else:
            self.unknown(line)  # shell echo, help text, "dwm> " alone ...
            return None
        if groups is None:
            return None
        return self._ranges(groups, pos, t)

    # -- the three line shapes: each gives [(id, x, y, z, range)] and the tag position or None

    def _lec_line(self, line: str):
        f = [p.strip() for p in line.split(",")]
        try:
            n = int(f[1])
            if not 0 <= n <= 32:
                raise ValueError(f"anchor count {n}")
        except (ValueError, IndexError) as e:
            self.broken(line, f"malformed DIST line ({e})")
            return None, None
        groups = []
        for j, tok in enumerate(f):
            if re.fullmatch(r"AN\d+", tok):
                g = self._lec_group(f[j + 1: j + 6])
                if g is None:
                    self._bad_group(line)
                else:
                    groups.append(g)
        pos = None
        if "POS" in f:
            k = f.index("POS")
            pos = self._numbers(line, f[k + 1: k + 4])  # x, y, z; the quality field is optional
        return groups, pos

    @staticmethod
    def _lec_group(g: list[str]):
        if len(g) != 5 or not _HEX4.match(g[0]):
            return None
        try:
            return (g[0].upper(), *(finite_float(v) for v in g[1:5]))
        except ValueError:
            return None

    def _les_line(self, line: str):
        groups, pos = [], None
        for tok in line.split():
            m = _LES_GROUP.match(tok)
            if m:
                groups.append((m.group(1).upper(), *(float(v) for v in m.group(2, 3, 4, 5))))
            elif _LES_EST.match(tok):
                pos = tuple(float(v) for v in _LES_EST.match(tok).group(1, 2, 3))
            elif not tok.startswith("le_us="):
                self._bad_group(line)
        return groups, pos

    def _accel_line(self, line: str):
        groups = [(m.group(1).upper(), *(int(v) / 1000.0 for v in m.group(2, 3, 4, 5)), int(m.group(6)))
                  for m in _ACC_GROUP.finditer(line)]  # the last field: the range's quality factor
        try:
            announced = int(line.split(";", 1)[0].split(",")[1])
        except (ValueError, IndexError):
            announced = len(groups)
        for _ in range(max(0, announced - len(groups))):
            self._bad_group(line)
        m = _ACC_POS.search(line)
        pos = tuple(int(v) / 1000.0 for v in m.group(1, 2, 3)) if m else None
        return groups, pos

    def _numbers(self, line: str, fields: list[str]):
        try:
            if len(fields) != 3:
                raise ValueError("expected x,y,z")
            return tuple(finite_float(v) for v in fields)
        except ValueError as e:
            self.broken(line, f"malformed position ({e})")
            return None

    def _bad_group(self, line: str) -> None:
        self.bad("dwm1001: broken anchor group",
                 f"dwm1001: skipped a corrupted anchor group, kept the rest: {line[:80]!r}")

    # -- from groups to range events

    def _ranges(self, groups, pos, t: float):
        self.range_records += bool(groups)  # held ranges count too: the line had them
        if pos is not None:
            self.height.note_device_z(pos[2])
        seen, known, fresh = set(), [], []
        for aid, x, y, z, r, *q in groups:  # q: the range's quality factor, when the line has one
            if aid in seen:  # a garbled line can repeat a group; the first intact one counts
                self.bad("dwm1001: repeated anchor group",
                         f"dwm1001: a second group for anchor {aid} in one line was left out")
                continue
            seen.add(aid)
            unset = (x, y, z) == (0.0, 0.0, 0.0)  # what an anchor whose position was never set says
            if not unset:
                self._announce(aid, x, y)
                known.append((x, y, z, r))
            fresh.append((t, aid, r, None if unset else z, q[0] if q else None))
        self.height.note_round(known)
        return self._release(fresh)

    def _release(self, fresh, force: bool = False):
        self._held += fresh
        tag_z = self.height.value()
        if tag_z is None and not force and len(self._held) <= self.config.height_hold_ranges:
            return []  # wait for the height: a guessed 0 would shorten every range
        held, self._held = self._held, []
        out = [self._project(*h, tag_z) for h in held]
        return [e for e in out if e is not None]

    def _project(self, t, aid, r, az, quality, tag_z):
        r = self.near_range(r, aid)  # within the antenna delay's margin: 0; below it: dropped
        if r is None:
            return None
        if az is None or tag_z is None:
            why = "anchor position not set" if az is None else "tag height unknown"
            self.note("dwm1001: range not projected",
                      f"dwm1001: range to {aid} used as measured (3-D): {why}")
            return RangeEvent(t, aid, r, signal=Signal.of(quality=quality))
        dz = az - tag_z
        if r * r < dz * dz:
            self.note("dwm1001: range below height difference",
                      f"dwm1001: range {r} m to {aid} is shorter than the height difference {dz:.2f} m")
            return None
        return RangeEvent(t, aid, math.sqrt(r * r - dz * dz), signal=Signal.of(quality=quality))

    def finish(self):
        return self.in_span(self._release([], force=True))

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
