"""A property of every device parser, on random records in every layout each one reads:

* a well-formed record gives exactly the ranges it carries that its device can measure (within
  the stated span, a near negative clamped to 0), nothing invented, none lost;
* a malformed record (a byte flipped in a checksummed frame, a structural field of a frame
  without one broken, junk inside a text record's measurement) gives no range from what was
  damaged: a whole-record format none at all, a format that keeps the intact groups of a line
  only those;
* every range any parser emits is finite and within its device's span.

The generators write the layouts from the format descriptions in each parser's docstring, not
through the parsers' own encoders, so a layout both sides misread the same way would still be
caught by the vendor vectors and fixtures elsewhere. Hypothesis is derandomised (the project's
setting): CI sees the same examples every run.
"""
from __future__ import annotations

import json
import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from nlink_frames import v12_anchor_frame
from rosam.core.events import RangeEvent
from rosam.live.config import LiveConfig
from rosam.live.formats import FORMATS, make_parser
from rosam.live.formats.base import NEAR_RANGE_MARGIN_M

TAG_Z = 1.5  # the tag height given to DWM1001 parsers; anchors sit at it, so projection is identity
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
JUNK = "x#!?~"  # characters no layout has inside a number; separators would make another layout


def span(fmt: str) -> float:
    return make_parser(fmt).max_range_m


def expected(r: float, fmt: str, clamps: bool = True) -> float | None:
    """What a device's reported range ``r`` should become: itself within the span, 0 for a
    near negative (formats that clamp), else nothing."""
    if r < 0:
        return 0.0 if clamps and r >= -NEAR_RANGE_MARGIN_M else None
    return r if r <= span(fmt) else None


def metres(scale: int, hi_m: float, negative: bool = True):
    """Device integers (``scale`` per metre) across the span, beyond it, near and far below 0."""
    parts = [st.integers(0, int(hi_m * scale)), st.integers(int(hi_m * scale) + 1, int(2 * hi_m * scale))]
    if negative:
        parts += [st.integers(-int(NEAR_RANGE_MARGIN_M * scale), -1), st.integers(-200 * scale, -int(scale) - 1)]
    return st.one_of(*parts)


def parse(fmt: str, data: bytes, step: int) -> list[RangeEvent]:
    p = make_parser(fmt, LiveConfig(tag_height=TAG_Z))
    out = [e for i in range(0, len(data), step) for e in p.feed(data[i:i + step], 0.0)] + p.finish()
    for e in out:
        assert isinstance(e, RangeEvent)
        assert math.isfinite(e.range) and 0.0 <= e.range <= p.max_range_m, (fmt, e)
    return out


def pairs(events) -> list[tuple[str, float]]:
    return sorted((e.anchor, round(e.range, 9)) for e in events)


def want(items) -> list[tuple[str, float]]:
    return sorted((a, round(r, 9)) for a, r in items if r is not None)


# -- well-formed records, one strategy per layout: (format, bytes, expected (anchor, range))

@st.composite
def csv_record(draw):
    cm = draw(metres(100, span("csv"), negative=False))
    aid = draw(st.from_regex(r"[A-Za-z0-9_]{1,8}", fullmatch=True))
    stamp = draw(st.sampled_from(["", "12.5,"]))
    return "csv", f"{stamp}{aid},{cm / 100:.2f}\r\n".encode(), [(aid, expected(cm / 100, "csv"))]


def _hex_ids(draw, n: int) -> list[str]:
    return draw(st.lists(st.integers(1, 0xFFFF).map(lambda v: f"{v:04X}"), min_size=n, max_size=n, unique=True))


def _dwm_groups(draw, scale: int):
    n = draw(st.integers(1, 6))
    ids = _hex_ids(draw, n)
    rng = draw(st.lists(metres(scale, span("dwm1001")), min_size=n, max_size=n))
    unset = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    return [(a, v / scale, u) for a, v, u in zip(ids, rng, unset)]


@st.composite
def dwm1001_lec(draw):
    g = _dwm_groups(draw, 100)
    parts = [f"DIST,{len(g)}"] + [
        f"AN{i},{a},{0 if u else 5:.2f},{0 if u else 3:.2f},{0 if u else TAG_Z:.2f},{r:.2f}" for i, (a, r, u) in enumerate(g)]
    parts += draw(st.sampled_from([[], ["POS,1.00,2.00,0.50"], ["POS,1.00,2.00,0.50,52"]]))
    return "dwm1001", (",".join(parts) + "\r\n").encode(), [(a, expected(r, "dwm1001")) for a, r, _ in g]


@st.composite
def dwm1001_les(draw):
    g = _dwm_groups(draw, 100)
    toks = [f"{a}[{0 if u else 5:.2f},{0 if u else 3:.2f},{0 if u else TAG_Z:.2f}]={r:.2f}" for a, r, u in g]
    toks += ["le_us=2576"] + draw(st.sampled_from([[], ["est[1.00,2.00,0.50,100]"]]))
    return "dwm1001", (" ".join(toks) + "\r\n").encode(), [(a, expected(r, "dwm1001")) for a, r, _ in g]


@st.composite
def dwm1001_accel(draw):
    g = _dwm_groups(draw, 1000)
    z = int(TAG_Z * 1000)
    body = ";".join(f"[AN{i},{a},{0 if u else 5000},{0 if u else 3000},{0 if u else z}]=[{round(r * 1000)},100]"
                    for i, (a, r, u) in enumerate(g))
    line = f"DIST,{len(g)};{body};POS=[1000,2000,500,58];UWBLOCALTIME,38439537;\r\n"
    return "dwm1001", line.encode(), [(a, expected(r, "dwm1001")) for a, r, _ in g]


@st.composite
def dwm1001_tlv(draw):
    n = draw(st.integers(1, 4))
    ids = _hex_ids(draw, n)
    mm = draw(st.lists(metres(1000, span("dwm1001-tlv"), negative=False), min_size=n, max_size=n))
    body = b"".join(struct.pack("<HIBiiiB", int(a, 16), v, 100, 5000, 3000, int(TAG_Z * 1000), 100)
                    for a, v in zip(ids, mm))
    resp = (b"\x40\x01\x00\x41\x0d" + struct.pack("<iiiB", 1000, 2000, 500, 90)
            + bytes([0x49, 1 + 20 * n, n]) + body)
    return "dwm1001-tlv", resp, [(a, expected(v / 1000, "dwm1001-tlv")) for a, v in zip(ids, mm)]


STATUSES = ["RX_TIMEOUT", "TX_FAILED", "RX_PHY_DEC_FAILED", "RX_MAC_IE_MISSING"]


def _fira_measurements(draw):
    n = draw(st.integers(1, 6))
    ids = _hex_ids(draw, n)
    cm = draw(st.lists(metres(100, span("dwm3001")), min_size=n, max_size=n))
    ok = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    fail = draw(st.sampled_from(STATUSES))
    return [(a, c, o, fail) for a, c, o in zip(ids, cm, ok)]


@st.composite
def dwm3001_ntf(draw):
    m = _fira_measurements(draw)
    blocks = [f'[mac_address=0x{a}, status="SUCCESS", distance[cm]={c}, nlos=0, RSSI=-72.5]' if o
              else f'[mac_address=0x{a}, status="{f}"]' for a, c, o, f in m]
    sep = draw(st.sampled_from([";\r\n ", "; ", ";"]))
    text = (f"SESSION_INFO_NTF: {{session_handle=1, sequence_number=5, block_index=5, n_measurements={len(m)}"
            + draw(st.sampled_from(["\r\n ", " "])) + sep.join(blocks) + "}\r\n")
    return "dwm3001", text.encode(), [(a, expected(c / 100, "dwm3001")) for a, c, o, _ in m if o]


@st.composite
def dwm3001_qani(draw):
    m = _fira_measurements(draw)
    results = [{"Addr": f"0x{a}", "Status": "Ok", "D_cm": c, "LPDoA_deg": 0.0, "LFoM": 0} if o
               else {"Addr": f"0x{a}", "Status": "Err"} for a, c, o, _ in m]
    indent = draw(st.sampled_from([None, 1]))
    text = json.dumps({"Block": draw(st.integers(0, 99999)), "results": results}, indent=indent)
    return "dwm3001", (text.replace("\n", "\r\n") + "\r\n").encode(), [
        (a, expected(c / 100, "dwm3001")) for a, c, o, _ in m if o]


@st.composite
def trek1000_mc(draw):
    n = draw(st.sampled_from([4, 8]))
    mask = draw(st.integers(0, (1 << n) - 1))
    mm = draw(st.lists(st.one_of(metres(1000, span("trek1000"), negative=False),
                                 st.integers(0x80000000, 0xFFFFFFFF)), min_size=n, max_size=n))
    debug = draw(st.sampled_from(["00024c24", "0"]))
    rx = draw(st.sampled_from(["", " -81.25", " -81.25 dBm", "".join(f" -{80 + i}.5" for i in range(n))]))
    line = f"mc {mask:02x} {' '.join(f'{v:08x}' for v in mm)} 095f c1 {debug} a0:3{rx}\r\n"
    exp = [(str(i), expected(v / 1000, "trek1000")) for i, v in enumerate(mm) if mask >> i & 1 and v < 0x80000000]
    return "trek1000", line.encode(), exp


@st.composite
def trek1000_rx_power_build(draw):
    """The RX-power build (trek1000.py): SOS flag first, -1 = no range, power %04x of -(dBm x 100)."""
    n = draw(st.sampled_from([4, 8]))
    mm = draw(st.lists(st.one_of(metres(1000, span("trek1000"), negative=False), st.just(0xFFFFFFFF),
                                 st.integers(0x80000000, 0xFFFFFFFE)), min_size=n, max_size=n))
    sos, power = draw(st.integers(0, 1)), draw(st.integers(4000, 12000))
    line = f"mc {sos:02x} {' '.join(f'{v:08x}' for v in mm)} 095f c1 00024c24 t2:0 {power:04x}\r\n"
    exp = [(str(i), expected(v / 1000, "trek1000")) for i, v in enumerate(mm) if v < 0x80000000]
    return "trek1000", line.encode(), exp


@st.composite
def makerfabs_line(draw):
    kind = draw(st.sampled_from(["from", "dist", "at", "json"]))
    hi = span("makerfabs")
    if kind in ("from", "dist"):
        cm = draw(metres(100, hi))
        aid = draw(st.integers(1, 0xFFFF).map(lambda v: f"{v:X}")) if kind == "from" else "0"
        text = (f"from: {aid}\t Range: {cm / 100:.2f} m\t RX power: -80.50 dBm" if kind == "from"
                else f"DIST: {cm / 100:.2f} m")
        return "makerfabs", (text + "\r\n").encode(), [(aid, expected(cm / 100, "makerfabs"))]
    cm = draw(st.lists(metres(100, hi), min_size=8, max_size=8))
    if kind == "at":
        mask = draw(st.integers(0, 255))
        text = (f"AT+RANGE=tid:{draw(st.integers(0, 63))},mask:{mask:02x},seq:{draw(st.integers(0, 255))},"
                f"range:({','.join(map(str, cm))}),rssi:({','.join('-77.93' if mask >> i & 1 else '0.00' for i in range(8))})")
        exp = [(str(i), expected(c / 100, "makerfabs")) for i, c in enumerate(cm) if mask >> i & 1]
    else:
        text = json.dumps({"id": draw(st.integers(0, 63)), "range": cm}, separators=(",", ":"))
        exp = [(str(i), expected(c / 100, "makerfabs")) for i, c in enumerate(cm) if c != 0]
    return "makerfabs", (text + "\r\n").encode(), exp


def _int24(v: int) -> bytes:
    return (v & 0xFFFFFF).to_bytes(3, "little")


def _checked(f: bytearray) -> bytes:
    f[-1] = sum(f[:-1]) & 0xFF
    return bytes(f)


def _nlink_refused(mm: list[int]) -> bool:
    return any(v > span("nlink") * 1000 for v in mm)  # one misread field refuses the whole frame


@st.composite
def nlink_tag_frame0(draw):
    mm = draw(st.lists(st.one_of(metres(1000, span("nlink"), negative=False), st.integers(-(1 << 23), -1)),
                       min_size=8, max_size=8))
    f = bytearray(128)
    # byte 3: today's role or NLink V1.2's reserved byte, any value; the distances read alike
    f[0:4] = bytes([0x55, 0x01, draw(st.integers(0, 255)), draw(st.sampled_from([2, 0xAB, 0, 255]))])
    for k, v in enumerate(mm):
        f[22 + 3 * k:25 + 3 * k] = _int24(v)
    exp = [] if _nlink_refused(mm) else [(str(k), v / 1000) for k, v in enumerate(mm) if v > 0]
    return "nlink", _checked(f), exp


@st.composite
def nlink_node_frame(draw):
    mark, (count_at, first, size, id_size) = draw(st.sampled_from(
        [(0x04, (118, 119, 13, 1)), (0x05, (20, 21, 7, 1)), (0x08, (23, 24, 10, 4))]))
    n = draw(st.integers(0, 6))
    ids = draw(st.lists(st.integers(0, 255), min_size=n, max_size=n, unique=True))
    mm = draw(st.lists(metres(1000, span("nlink"), negative=False), min_size=n, max_size=n))
    role = draw(st.sampled_from([1, 2]))  # an anchor lists tags, a tag lists anchors
    f = bytearray(first + n * size + 1)
    f[0:2] = bytes([0x55, mark])
    f[2:4] = struct.pack("<H", len(f))
    f[4], f[5] = role, 7
    f[count_at] = n
    for i, (other, v) in enumerate(zip(ids, mm)):
        o = first + i * size
        f[o] = 2 if role == 1 else 1
        f[o + 1:o + 1 + id_size] = other.to_bytes(id_size, "little")
        f[o + 1 + id_size:o + 4 + id_size] = _int24(v)
        f[o + 4 + id_size], f[o + 5 + id_size] = 177, 159  # fp_rssi, rx_rssi: -88.5, -79.5 dBm
    exp = [] if _nlink_refused(mm) else [(str(7 if role == 1 else a), v / 1000) for a, v in zip(ids, mm) if v > 0]
    return "nlink", _checked(f), exp


@st.composite
def nlink_node_frame4(draw):
    tags = draw(st.lists(st.integers(0, 255), min_size=1, max_size=3, unique=True))
    body, exp, all_mm = bytearray(), [], []
    for tag in tags:
        n = draw(st.integers(0, 4))
        anchors = draw(st.lists(st.integers(0, 255), min_size=n, max_size=n, unique=True))
        mm = draw(st.lists(metres(1000, span("nlink"), negative=False), min_size=n, max_size=n))
        body += bytes([tag, 0, 0, 50, n]) + b"".join(bytes([a]) + _int24(v) for a, v in zip(anchors, mm))
        exp += [(str(a), v / 1000) for a, v in zip(anchors, mm) if v > 0]
        all_mm += mm
    f = bytearray(21) + body + b"\x00"
    f[0:2] = b"\x55\x06"
    f[2:4] = struct.pack("<H", len(f))
    f[4], f[5], f[20] = 1, 0, len(tags)
    return "nlink", _checked(f), [] if _nlink_refused(all_mm) else exp


def _anchor_frame0(slots) -> bytearray:
    f = bytearray(896)
    f[0:2] = b"\x55\x00"
    for s in range(30):
        f[2 + 27 * s] = 0xFF
    for s, (tag, cm) in enumerate(slots):
        o = 2 + 27 * s
        f[o], f[o + 1] = tag, 2
        struct.pack_into("<8H", f, o + 11, *cm)
    f[893], f[894], f[895] = 0, 3, 0xEE
    return f


@st.composite
def nlink_anchor_frame0(draw):
    tags = draw(st.lists(st.integers(0, 254), min_size=1, max_size=5, unique=True))
    slots = [(t, draw(st.lists(st.integers(0, 0xFFFF), min_size=8, max_size=8))) for t in tags]
    refused = any(c * 10 > span("nlink") * 1000 for _, cm in slots for c in cm)
    exp = [] if refused else [(str(k), c / 100) for _, cm in slots for k, c in enumerate(cm) if c > 0]
    return "nlink", bytes(_anchor_frame0(slots)), exp


@st.composite
def nlink_anchor_frame0_v12(draw):
    tags = draw(st.lists(st.integers(0, 254), min_size=1, max_size=5, unique=True))
    slots = []
    for t in tags:
        ids = draw(st.lists(st.integers(0, 7), min_size=0, max_size=4, unique=True))
        mm = draw(st.lists(metres(1000, span("nlink")), min_size=len(ids), max_size=len(ids)))
        groups = list(zip(ids, mm)) + [(0xFF, draw(st.integers(-(1 << 23), (1 << 23) - 1)))] * (4 - len(ids))
        slots.append((t, groups))
    every = [mm for _, g in slots for a, mm in g if a != 0xFF]
    refused = any(mm > span("nlink") * 1000 or mm < -NEAR_RANGE_MARGIN_M * 1000 for mm in every)
    exp = [] if refused else [(str(a), max(mm, 0) / 1000) for _, g in slots for a, mm in g if a != 0xFF and mm != 0]
    reserved = draw(st.integers(0, 255).filter(lambda v: v not in (1, 3)))  # see malformed()
    return "nlink", v12_anchor_frame(slots, reserved=reserved), exp


LAYOUTS = {
    "csv": csv_record, "dwm1001 lec": dwm1001_lec, "dwm1001 les": dwm1001_les,
    "dwm1001 accelerometer": dwm1001_accel, "dwm1001-tlv": dwm1001_tlv,
    "dwm3001 SESSION_INFO_NTF": dwm3001_ntf, "dwm3001 QANI": dwm3001_qani, "trek1000 mc": trek1000_mc,
    "trek1000 RX-power build": trek1000_rx_power_build,
    "makerfabs": makerfabs_line, "nlink Tag_Frame0": nlink_tag_frame0, "nlink Node_Frame2/3/5": nlink_node_frame,
    "nlink Node_Frame4": nlink_node_frame4, "nlink Anchor_Frame0": nlink_anchor_frame0,
    "nlink Anchor_Frame0 V1.2": nlink_anchor_frame0_v12,
}


def test_every_format_has_a_layout_here():
    assert {name.split()[0] for name in LAYOUTS} == set(FORMATS)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@SETTINGS
@given(data=st.data(), reps=st.integers(1, 3), step=st.sampled_from([1, 7, 64, 10_000]))
def test_well_formed_records_give_exactly_their_measurable_ranges(layout, data, reps, step):
    fmt, record, exp = data.draw(LAYOUTS[layout]())
    got = parse(fmt, record * reps, step)
    assert pairs(got) == want(exp * reps), (layout, record)


# -- malformed records: (format, bytes, ranges still allowed from the undamaged rest)

def _flip(draw, frame: bytes) -> bytes:
    i = draw(st.integers(0, len(frame) - 1))
    b = bytearray(frame)
    b[i] ^= draw(st.integers(1, 255))
    return bytes(b)


def _corrupt_text(draw, record: bytes, start: int, token: str) -> bytes:
    """``record`` with junk inside ``token`` (a measurement's number), found from ``start``."""
    text = record.decode()
    at = text.index(token, start)
    k = draw(st.integers(1, len(token))) if len(token) > 1 else 1
    return (text[:at + k] + draw(st.sampled_from(JUNK)) + text[at + k:]).encode()


def _other_than(*good):
    """A byte value that is not one of ``good``, the neighbours of the good ones first (the
    values a layout check most easily lets through)."""
    near = [v for g in good for v in (g - 1, g + 1, 0, 3) if 0 <= v <= 255 and v not in good]
    return st.one_of(st.sampled_from(near), st.integers(0, 255).filter(lambda v: v not in good))


@st.composite
def malformed(draw, layout: str):
    fmt, record, exp = draw(LAYOUTS[layout]())
    if layout == "nlink Anchor_Frame0":  # no checksum: only a broken structure can be seen
        f = bytearray(record)
        used = [s for s in range(30) if f[2 + 27 * s] != 0xFF]
        s = 2 + 27 * draw(st.sampled_from(used))
        how = draw(st.sampled_from(["tail", "slot role", "sender role", "distance", "twice"]))
        if how == "tail":
            f[895] = draw(_other_than(0xEE))
        elif how == "slot role":
            f[s + 1] = draw(_other_than(2))
        elif how == "sender role":
            f[894] = draw(_other_than(1, 3))
        elif how == "distance":
            struct.pack_into("<H", f, s + 11 + 2 * draw(st.integers(0, 7)), draw(st.integers(50_001, 0xFFFF)))
        else:
            f[2 + 27 * 29], f[2 + 27 * 29 + 1] = f[s], 2  # the same tag in a second slot
        return layout, fmt, bytes(f), []
    if layout == "nlink Anchor_Frame0 V1.2":  # no checksum: its structure and plausible fields
        f = bytearray(record)
        used = [2 + 27 * s for s in range(30) if f[2 + 27 * s] != 0xFF]
        o = draw(st.sampled_from(used))
        g = o + 11 + 4 * draw(st.integers(0, 3))
        how = draw(st.sampled_from(["tail", "slot byte", "anchor id", "same anchor", "distance", "twice"]))
        if how == "tail":
            f[895] = draw(_other_than(0xEE))
        elif how == "slot byte":  # neither V1.2's reserved 0 nor today's tag role 2 (a frame whose
            f[o + 1] = draw(_other_than(0, 2))  # byte 894 is 1 or 3 and slot bytes 2 is today's)
        elif how == "anchor id":
            f[g] = draw(st.integers(8, 254))
        elif how == "same anchor":
            f[o + 11:o + 15], f[o + 15:o + 19] = bytes([3]) + _int24(1000), bytes([3]) + _int24(2000)
        elif how == "distance":
            f[g] = draw(st.integers(0, 7)) if f[g] == 0xFF else f[g]  # (a duplicate id: refused too)
            f[g + 1:g + 4] = _int24(draw(st.one_of(st.integers(500_001, (1 << 23) - 1),
                                                   st.integers(-(1 << 23), -501))))
        else:
            f[2 + 27 * 29] = f[o]  # the same tag in a second slot
        return layout, fmt, bytes(f), []
    if layout == "dwm1001-tlv":  # no checksum either: its lengths and types are what is checked
        f = bytearray(record)
        i = draw(st.sampled_from([18, 19, 20]))  # the distances' type, length, count
        f[i] = draw(st.integers(0, 255).filter(lambda v, old=f[i]: v != old and not (i == 18 and v == 0x48)))
        return layout, fmt, bytes(f), []
    if fmt == "nlink":
        return layout, fmt, _flip(draw, record), []  # any byte of a checksummed frame
    if fmt == "trek1000":  # any field after "mc": mask, ranges, tail, reporter, RX powers
        f = record.decode().split()
        i = draw(st.integers(1, len(f) - 1))
        return layout, fmt, _corrupt_text(draw, record, len(" ".join(f[:i])), f[i]), []
    # text: junk inside one measurement's number; the other measurements of a format that
    # reads groups on their own (dwm1001) may stay, nothing else may
    numbers = [(a, r) for a, r in exp]
    if not numbers:
        return layout, fmt, record, exp  # nothing to damage (every measurement failed or masked)
    victim = draw(st.sampled_from(range(len(numbers))))
    start, token = _range_token(layout, record, numbers[victim][0])
    bad = _corrupt_text(draw, record, start, token)
    keep = [x for j, x in enumerate(exp) if j != victim] if fmt == "dwm1001" else []
    return layout, fmt, bad, keep


def _range_token(layout: str, record: bytes, anchor: str) -> tuple[int, str]:
    """Where to look from, and the text of ``anchor``'s measurement in ``record`` (the field
    junk goes into): its group where the format reads groups, else its number."""
    text = record.decode()
    if layout == "dwm1001 lec":
        f = text.strip().split(",")
        return text.index(f",{anchor},"), ",".join(f[f.index(anchor) + 1:f.index(anchor) + 5])
    if layout == "dwm1001 les":
        return 0, next(t for t in text.split() if t.startswith(anchor + "["))
    if layout == "dwm1001 accelerometer":
        return 0, next(g for g in text.split(";") if f",{anchor}," in g)
    if layout == "csv":
        return text.rindex(","), text.strip().split(",")[-1]
    if layout in ("trek1000 mc", "trek1000 RX-power build"):
        f = text.split()
        return len(" ".join(f[:2 + int(anchor)])), f[2 + int(anchor)]
    if layout == "makerfabs":
        if text.startswith("AT+RANGE"):
            return text.index("range:("), text.split("range:(")[1].split(")")[0]
        if text.startswith("{"):
            return text.index('"range":['), text.split('"range":[')[1].split("]")[0]
        key = "Range:" if text.startswith("from") else "DIST:"
        return text.index(key), text.split(key)[1].split()[0]
    if layout.startswith("dwm3001"):
        key = "distance[cm]=" if "SESSION_INFO_NTF" in text else '"D_cm": '
        at = text.index(key, text.index(f"0x{anchor}")) + len(key)
        return at, text[at:].split(",")[0].split("]")[0].split("}")[0].strip()
    raise AssertionError(layout)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@SETTINGS
@given(data=st.data(), step=st.sampled_from([1, 7, 10_000]))
def test_malformed_records_give_no_range_from_what_was_damaged(layout, data, step):
    layout, fmt, bad, allowed = data.draw(malformed(layout))
    got = pairs(parse(fmt, bad, step))
    keep = want(allowed)
    assert all(g in keep for g in got), (layout, bad, got)
