"""`nlink`: Nooploop LinkTrack binary frames, header 0x55 then a function mark.

Layouts as in the vendor's nlink_unpack (nooploop-dev/nlink_parser, src/utils/nlink_unpack),
all little-endian, distances int24 in mm unless said:

    0x01 Tag_Frame0     128 bytes: 2 id, 3 role, 22 dis_arr (8 x int24, anchor index 0-7)
    0x00 Anchor_Frame0  896 bytes, no checksum but a 0xEE tail: 30 tag slots of 27 bytes from 2
                        (id, 0xFF = empty; role; pos 3 x int24; dis_arr 8 x uint16 in cm)
    0x04 Node_Frame2    length at 2 (uint16): 4 role, 5 id, 118 node count, nodes of 13 bytes
                        from 119 (role, id, dis int24, fp_rssi, rx_rssi, system_time, 2 reserved)
    0x05 Node_Frame3    same, 20 count, nodes of 7 bytes from 21 (role, id, dis, fp_rssi, rx_rssi)
    0x08 Node_Frame5    4 role, 5 id (uint32), 23 count, nodes of 10 bytes from 24 (id uint32)
    0x06 Node_Frame4    an anchor's report of every tag: 20 tag count, from 21 per tag: id,
                        2 reserved, voltage, anchor count, then (anchor id, dis int24) each
    0x02, 0x03, 0x07, 0x09: other length-prefixed frames without tag-anchor ranges: skipped.

A frame that passes its header, length and checksum (or tail) is then checked for its layout.
NLink frames carry no version field, and older firmware (NLink V1.2) sends frames of the same
header and length laid out otherwise: its Anchor_Frame0, read as today's, gives 650.24 m,
509.45 m and 0.13 m with no error. The V1.2 layouts, as in the vendor's V1.2 unpack example
("LinkTrack Nlink V1.2", v1.2.1 2019-07-15; the same headers in Style71/UWBLocating_cpp):

    0x00 Anchor_Frame0 V1.2  896 bytes, 0xEE tail: 30 tag slots of 27 bytes from 2 (id, 0xFF =
                             empty; a reserved byte, 0; pos 3 x int24 mm; 4 x (anchor id, int24
                             dis in mm), anchor id 0xFF = no anchor); 887 voltage, 889 system
                             time, 893 id, 894 reserved, 895 tail
    0x01 Tag_Frame0 V1.2     as today's but byte 3 reserved (today: the role); dis_arr the same

The slot's second byte tells the Anchor_Frame0 layouts apart: today's tag role (2) or V1.2's
reserved 0; a frame with both, or neither, is of no known layout. Today's layout then needs
the sender to be an anchor or console, V1.2 its anchor ids to be 0-7 (or 0xFF) and distinct;
both need a tag in one slot only and every distance within the family's span (a V1.2 int24
distance no lower than the near-range margin). A Tag_Frame0 whose byte 3 is no LinkTrack role
is V1.2's (its distances are where today's are). A frame that fails is refused whole, counted
as a frame of unknown layout: once one field is misread none of it is trusted.
Node_Frame2/3/5 give each range's first-path and total received power (fp_rssi, rx_rssi, in
-0.5 dBm steps), kept as the range's signal. Their nodes carry their role: a tag's (or DR-mode
node's) distance to another tag or node is a tag-to-tag distance (``RobotRangeEvent``, from the
sender to the node), a distance between two anchors is skipped and noted, and any other pair is
a tag-to-anchor range.

Every frame but Anchor_Frame0 ends in a checksum (sum of the other bytes mod 256). Framing
resynchronises on the next 0x55 after a bad frame; skipped bytes are counted once per run of
garbage, whatever the chunking, and a bad frame once: the headers its own bytes happen to
contain while resynchronising are not more bad frames. A distance of 0 means "no range". Anchor ids are the anchor
index or node id ("0".."7"); the measuring tag's id goes into the event's ``tag``.
"""
from __future__ import annotations

import struct

from rosam.core.events import RangeEvent, RobotRangeEvent, Signal

from .base import LINKTRACK_SPAN_M, NEAR_RANGE_MARGIN_M, Parser

FRAME_LEN = 128  # Tag_Frame0
HEADER = b"\x55\x01"
DIS_OFFSET = 22
N_ANCHORS = 8
ANCHOR_FRAME_LEN, ANCHOR_TAIL = 896, 0xEE
ROLE_NODE, ROLE_ANCHOR, ROLE_TAG, ROLE_CONSOLE = 0, 1, 2, 3
MOBILE_ROLES = (ROLE_NODE, ROLE_TAG)  # what moves: a tag, or a node of distributed ranging (DR mode)
V12_RESERVED = 0  # V1.2 Anchor_Frame0 slot byte 1 (the vendor's V1.2 frame has 0 in every used slot)
V12_GROUPS, V12_NO_ANCHOR = 4, 0xFF
MAX_ROLE = 6  # linktrack_role_e: node, anchor, tag, console, dt master, dt slave, monitor
MAX_FRAME = 2048  # longer "length fields" are garbage that happens to follow a 0x55
# function mark -> (node count offset, first node offset, node size, id size); None: no ranges
NODE_FRAMES = {0x04: (118, 119, 13, 1), 0x05: (20, 21, 7, 1), 0x08: (23, 24, 10, 4)}
NODE_FRAME4 = 0x06
OTHER_FRAMES = {0x02, 0x03, NODE_FRAME4, 0x07, 0x09}


class UnknownLayout(ValueError):
    """A frame of a known header and length whose fields are not today's layout."""


def _int24(b: bytes, i: int) -> int:
    v = b[i] | b[i + 1] << 8 | b[i + 2] << 16
    return v - (1 << 24) if v & 0x800000 else v


class NlinkParser(Parser):
    name = "nlink"
    binary = True
    max_range_m = LINKTRACK_SPAN_M

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._skipped = 0
        self._inside_bad = 0  # bytes of the last bad frame not yet skipped: resync candidates
        self._run_had_bad_frame = False  # the garbage run began with a counted bad frame

    def feed(self, data: bytes, t: float):
        self._buf += data
        out = []
        while True:
            i = self._buf.find(b"\x55")
            if i < 0:
                self._skip(len(self._buf))
                break
            self._skip(i)
            n = self._frame_length()
            if n is None:
                break  # wait for more bytes
            if n == 0:
                self._skip(1)  # not a frame after all
                continue
            frame = bytes(self._buf[:n])
            if not self._intact(frame):
                if self._inside_bad <= 0:
                    self.bad("nlink: bad checksum", "nlink: dropped a frame with a bad checksum")
                    self._inside_bad, self._run_had_bad_frame = n, True
                self._skip(1)  # resync: the next header may start inside this "frame"
                continue
            del self._buf[:n]
            self._inside_bad = 0
            self._report_skipped()
            self.records_ok += 1
            events = self._safe(self._frame, frame, t)
            self.range_records += bool(events)
            out += events
        return out

    def _frame_length(self) -> int | None:
        """Bytes of the frame starting the buffer; 0 when it cannot be one, None: need more."""
        b = self._buf
        if len(b) < 2:
            return None
        mark = b[1]
        if mark in (0x00, 0x01):
            n = ANCHOR_FRAME_LEN if mark == 0x00 else FRAME_LEN
            return n if len(b) >= n else None
        if mark not in NODE_FRAMES and mark not in OTHER_FRAMES:
            return 0
        if len(b) < 4:
            return None
        n = b[2] | b[3] << 8
        if not 5 <= n <= MAX_FRAME:
            return 0
        if mark in NODE_FRAMES:
            count_at, first, size, _ = NODE_FRAMES[mark]
            if len(b) <= count_at:
                return None
            if n != first + b[count_at] * size + 1:  # the count must fill the stated length
                return 0
        return n if len(b) >= n else None

    @staticmethod
    def _intact(frame: bytes) -> bool:
        if frame[1] == 0x00:  # no checksum: the tail byte and sane roles in the used slots
            return frame[-1] == ANCHOR_TAIL and all(
                frame[3 + 27 * s] <= 3 for s in range(30) if frame[2 + 27 * s] != 0xFF)
        return sum(frame[:-1]) & 0xFF == frame[-1]

    def _skip(self, n: int) -> None:
        if n > 0:
            self._skipped += n
            self._inside_bad -= n
            del self._buf[:n]

    def _report_skipped(self) -> None:
        if self._skipped:
            # The bytes of a bad frame already counted are not a second piece of evidence.
            count = self.note if self._run_had_bad_frame else self.bad
            count("nlink: garbage bytes", f"nlink: skipped {self._skipped} bytes before a frame header")
            self._skipped = 0
        self._run_had_bad_frame = False

    def finish(self):
        self._skip(len(self._buf))  # a partial frame at the end of a capture
        self._report_skipped()
        return []

    def reset(self) -> None:
        super().reset()
        self._skipped = self._inside_bad = 0
        self._run_had_bad_frame = False

    def _frame(self, frame: bytes, t: float):
        try:
            return self._decode(frame, t)
        except UnknownLayout as e:
            self.bad("nlink: frame of unknown layout",
                     f"nlink: refused a frame 55 {frame[1]:02x} ({len(frame)} bytes) not in today's NLink layout "
                     f"({e}): neither today's layout nor NLink V1.2's")
            return []

    def _check_mm(self, mm: int) -> None:
        if mm > self.max_range_m * 1000:
            raise UnknownLayout(f"distance {mm / 1000:.2f} m beyond the {self.max_range_m:g} m span")

    @staticmethod
    def _check_role(role: int, what: str, allowed=None) -> None:
        if role > MAX_ROLE or (allowed is not None and role not in allowed):
            raise UnknownLayout(f"{what} role {role}")

    def _decode(self, frame: bytes, t: float):
        mark = frame[1]
        if mark == 0x01:
            return self._tag_frame0(frame, t)
        if mark == 0x00:
            return self._anchor_frame0(frame, t)
        if mark in NODE_FRAMES:
            return self._node_frame(frame, t, *NODE_FRAMES[mark])
        if mark == NODE_FRAME4:
            return self._node_frame4(frame, t)
        self.note("nlink: frame without ranges", f"nlink: skipped a frame of function mark 0x{mark:02x}")
        return []

    def _tag_frame0(self, frame: bytes, t: float):
        tag = str(frame[2])
        # Byte 3 is the role today and reserved in V1.2; the distances are read alike.
        if frame[3] > MAX_ROLE:
            self.note("nlink: NLink V1.2 frame", "nlink: read a Tag_Frame0 of NLink V1.2 (byte 3 reserved, not a role)")
        out = []
        for k in range(N_ANCHORS):
            mm = _int24(frame, DIS_OFFSET + 3 * k)
            self._check_mm(mm)
            if mm > 0:
                out.append(RangeEvent(t, str(k), mm / 1000.0, robot=tag))
        return out

    def _anchor_frame0(self, frame: bytes, t: float):
        used = [2 + 27 * s for s in range(30) if frame[2 + 27 * s] != 0xFF]  # 0xFF: empty slot
        tags = [frame[o] for o in used]
        if len(set(tags)) != len(tags):
            raise UnknownLayout("a tag in two slots")
        second = {frame[o + 1] for o in used}
        if second <= {V12_RESERVED} and used:
            return self._anchor_frame0_v12(frame, t, used)
        self._check_role(frame[ANCHOR_FRAME_LEN - 2], "sender", (ROLE_ANCHOR, ROLE_CONSOLE))
        out = []
        for o in used:
            self._check_role(frame[o + 1], "tag slot", (ROLE_TAG,))
            dis = struct.unpack_from("<8H", frame, o + 11)
            for cm in dis:
                self._check_mm(cm * 10)
            out += [RangeEvent(t, str(k), cm / 100.0, robot=str(frame[o])) for k, cm in enumerate(dis) if cm > 0]
        return out

    def _anchor_frame0_v12(self, frame: bytes, t: float, used: list[int]):
        """NLink V1.2: per tag slot 4 (anchor id, int24 mm) groups from byte 11 of the slot."""
        out = []
        for o in used:
            groups = [(frame[o + 11 + 4 * g], _int24(frame, o + 12 + 4 * g)) for g in range(V12_GROUPS)]
            ids = [a for a, _ in groups if a != V12_NO_ANCHOR]
            if any(a >= N_ANCHORS for a in ids) or len(set(ids)) != len(ids):
                raise UnknownLayout(f"V1.2 anchor ids {ids}")
            for a, mm in groups:
                if a == V12_NO_ANCHOR:
                    continue  # no anchor in this group: its distance field is not a range
                if mm < -NEAR_RANGE_MARGIN_M * 1000:
                    raise UnknownLayout(f"V1.2 distance {mm / 1000:.3f} m")
                self._check_mm(mm)
                r = self.near_range(mm / 1000.0, str(a)) if mm < 0 else mm / 1000.0
                if r is not None and mm != 0:  # 0: no range, as in today's frames
                    out.append(RangeEvent(t, str(a), r, robot=str(frame[o])))
        if used:
            self.note("nlink: NLink V1.2 frame", "nlink: read an Anchor_Frame0 of NLink V1.2 (older firmware)")
        return out

    def _node_frame(self, frame: bytes, t: float, count_at: int, first: int, size: int, id_size: int):
        role = frame[4]
        self._check_role(role, "sender")
        me = int.from_bytes(frame[5:5 + id_size], "little")
        out: list[RangeEvent | RobotRangeEvent] = []
        for i in range(frame[count_at]):
            o = first + i * size
            self._check_role(frame[o], "node")
            other = int.from_bytes(frame[o + 1:o + 1 + id_size], "little")
            at = o + 1 + id_size
            mm = _int24(frame, at)
            self._check_mm(mm)
            if mm <= 0:
                continue
            # A tag lists the anchors it ranged to; an anchor (console mode) lists the tags. Each
            # listed node says its role: a tag (or a DR-mode node) listed by a tag is a distance
            # between two tags, one between two anchors is no robot's.
            signal = Signal.of(rx_dbm=frame[at + 4] / -2.0, fp_dbm=frame[at + 3] / -2.0)
            mobile = role in MOBILE_ROLES, frame[o] in MOBILE_ROLES
            if all(mobile):
                out.append(RobotRangeEvent(t, str(me), str(other), mm / 1000.0, signal=signal))
            elif not any(mobile) and role == frame[o] == ROLE_ANCHOR:
                self.note("nlink: anchor-to-anchor distance", "nlink: skipped a distance between two anchors")
            else:
                anchor, tag = (me, other) if role == ROLE_ANCHOR else (other, me)
                out.append(RangeEvent(t, str(anchor), mm / 1000.0, robot=str(tag), signal=signal))
        return out

    def _node_frame4(self, frame: bytes, t: float):
        out, o = [], 21
        for _ in range(frame[20]):
            if o + 5 > len(frame) - 1:
                raise ValueError("tag list runs past the frame")
            tag, n = frame[o], frame[o + 4]
            o += 5
            if o + 4 * n > len(frame) - 1:
                raise ValueError("anchor list runs past the frame")
            for k in range(n):
                mm = _int24(frame, o + 4 * k + 1)
                self._check_mm(mm)
                if mm > 0:
                    out.append(RangeEvent(t, str(frame[o + 4 * k]), mm / 1000.0, robot=str(tag)))
            o += 4 * n
        return out


def encode(t: float, ranges: dict[str, float], tag: tuple[float, float, float] | None = None,
           tag_id: str = "0", **_) -> bytes:
    """One Tag_Frame0 of tag ``tag_id`` with ``ranges`` keyed by anchor index "0".."7"."""
    f = bytearray(FRAME_LEN)
    f[0:2] = HEADER
    f[2], f[3] = int(tag_id), ROLE_TAG
    if tag:
        for j, v in enumerate(tag):
            f[4 + 3 * j: 7 + 3 * j] = (int(round(v * 1000)) & 0xFFFFFF).to_bytes(3, "little")
    for a, r in ranges.items():
        k = int(a)
        f[DIS_OFFSET + 3 * k: DIS_OFFSET + 3 * k + 3] = (max(0, int(round(r * 1000))) & 0x7FFFFF).to_bytes(3, "little")
    struct.pack_into("<I", f, 108, int(t * 1000) & 0xFFFFFFFF)  # local_time, ms
    f[127] = sum(f[:127]) & 0xFF
    return bytes(f)


def encode_node_frame2(t: float, me: str, nodes: list[tuple[int, str, float]], role: int = ROLE_TAG) -> bytes:
    """One Node_Frame2 of node ``me`` (``role``) listing ``nodes`` as (role, id, distance m): a
    tag's distances to other tags are how LinkTrack reports tag-to-tag ranges."""
    count_at, first, size, _ = NODE_FRAMES[0x04]
    f = bytearray(first + size * len(nodes) + 1)
    f[0:2] = b"\x55\x04"
    f[2:4] = len(f).to_bytes(2, "little")
    f[4], f[5] = role, int(me)
    struct.pack_into("<I", f, 6, int(t * 1000) & 0xFFFFFFFF)  # system_time, ms
    f[count_at] = len(nodes)
    for i, (r, node, d) in enumerate(nodes):
        o = first + i * size
        f[o], f[o + 1] = r, int(node)
        f[o + 2:o + 5] = (max(0, round(d * 1000)) & 0x7FFFFF).to_bytes(3, "little")
        f[o + 5], f[o + 6] = 160, 150  # fp_rssi, rx_rssi: -80 and -75 dBm in -0.5 dBm steps
    f[-1] = sum(f[:-1]) & 0xFF
    return bytes(f)
