"""Issue 24, defect 4's second half: the old LinkTrack firmware's (NLink V1.2) frames are read
right, from the vendor's own V1.2 vectors (tests/fixtures/nlink_v12_vectors.hex) and from
frames composed here in the V1.2 layout (rosam/live/formats/nlink.py's docstring); a frame of
neither layout stays refused, loudly."""
from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import pytest

from nlink_frames import v12_anchor_frame
from rosam.core.events import RangeEvent
from rosam.live.formats import make_parser

FIX = Path(__file__).parent / "fixtures"


def v12_frames() -> dict[str, bytes]:
    out, name = {}, None
    for line in (FIX / "nlink_v12_vectors.hex").read_text().splitlines():
        if line.startswith("# ") and "(0x55" in line:
            name = line[2:].split(" ")[0]
            out[name] = b""
        elif line and not line.startswith("#"):
            out[name] += bytes.fromhex(line)
    return out


def ranges(events):
    return [(e.robot, e.anchor, round(e.range, 6)) for e in events if isinstance(e, RangeEvent)]


def test_the_vendors_v12_vectors_are_whole_frames():
    f = v12_frames()
    assert len(f["Anchor_Frame0_V12"]) == 896 and f["Anchor_Frame0_V12"][-1] == 0xEE
    t = f["Tag_Frame0_V12"]
    assert len(t) == 128 and sum(t[:-1]) & 0xFF == t[-1]  # the documented sum checksum holds


def test_v12_anchor_frame0_is_read_right():
    frame = v12_frames()["Anchor_Frame0_V12"]
    # today's layout on these bytes: the 650.24 m, 509.45 m and 0.13 m
    assert struct.unpack_from("<3H", frame, 2 + 11) == (65024, 13, 50945)
    p = make_parser("nlink")
    assert ranges(p.feed(frame * 2, 1.0)) == 2 * [
        ("0", "0", 3.582), ("0", "1", 3.015), ("0", "2", 3.311), ("0", "3", 3.716),
        ("2", "0", 3.691), ("2", "1", 2.989), ("2", "3", 3.758)]
    assert p.bad_records == 0 and p.problems.counts["nlink: NLink V1.2 frame"] == 2


def test_v12_tag_frame0_is_read_right():
    p = make_parser("nlink")
    assert ranges(p.feed(v12_frames()["Tag_Frame0_V12"], 1.0)) == [
        ("0", "0", 4.365), ("0", "1", 2.683), ("0", "2", 0.578), ("0", "3", 4.188)]
    assert p.bad_records == 0


GOOD = [(5, [(0, 1234), (1, 20_000), (3, -120), (0xFF, 999_999)]),
        (9, [(2, 0), (7, 499_999), (4, 1), (6, 2500)])]


def test_a_composed_v12_frame_is_read_right():
    p = make_parser("nlink")
    ev = p.feed(v12_anchor_frame(GOOD), 1.0)
    assert ranges(ev) == [("5", "0", 1.234), ("5", "1", 20.0), ("5", "3", 0.0),  # -12 cm: a near range
                          ("9", "7", 499.999), ("9", "4", 0.001), ("9", "6", 2.5)]
    assert p.problems.counts["nlink: negative range clamped to 0"] == 1 and p.bad_records == 0


@pytest.mark.parametrize("slots,why", [
    ([(5, [(0, 1234), (8, 1000), (0xFF, 0), (0xFF, 0)])], "anchor id 8: V1.2 anchors are 0-7"),
    ([(5, [(0, 1234), (0, 1000), (0xFF, 0), (0xFF, 0)])], "the same anchor twice"),
    ([(5, [(0, 600_000), (0xFF, 0), (0xFF, 0), (0xFF, 0)])], "600 m: beyond the span"),
    ([(5, [(0, -900), (0xFF, 0), (0xFF, 0), (0xFF, 0)])], "-0.9 m: below the near-range margin"),
    ([(5, [(0, 1234)] * 1 + [(0xFF, 0)] * 3), (5, [(1, 1000)] + [(0xFF, 0)] * 3)], "a tag in two slots"),
])
def test_an_implausible_v12_frame_is_refused_whole(slots, why):
    p = make_parser("nlink")
    assert p.feed(v12_anchor_frame(slots), 1.0) == [], why
    assert p.problems.counts["nlink: frame of unknown layout"] == 1


def test_a_frame_of_neither_layout_is_refused():
    f = bytearray(v12_anchor_frame(GOOD))
    f[2 + 27 + 1] = 2  # the second slot says "tag role" (today's), the first "reserved" (V1.2's)
    p = make_parser("nlink")
    assert p.feed(bytes(f), 1.0) == [] and p.problems.counts["nlink: frame of unknown layout"] == 1
    assert p.feed(v12_anchor_frame(GOOD, tail=0xED), 1.0) == []  # no tail: not a frame at all
    assert p.problems.counts["nlink: bad checksum"] == 1


def test_a_v12_capture_exports_its_ranges(tmp_path):
    cap = tmp_path / "v12.bin"
    cap.write_bytes(v12_frames()["Anchor_Frame0_V12"] * 3)
    out = tmp_path / "log.jsonl"
    r = subprocess.run([sys.executable, "-m", "rosam", "export", f"capture:{cap}?format=nlink", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and out.exists()
