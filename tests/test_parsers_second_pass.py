"""Issue 24: what a second set of real captures broke, each on a fixture built from the same
pattern (the bytes are made here, in the shapes the modules print; tests/fixtures/README.md
says where each shape comes from), and the formats added with it."""
from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from rosam.core.events import RangeEvent, Signal
from rosam.live.config import LiveConfig
from rosam.live.formats import make_parser
from rosam.live.formats.sniff import best_format

FIX = Path(__file__).parent / "fixtures"


def _open(path: Path, **options):
    from rosam.config import load_config
    from rosam.replay import open_capture
    src = open_capture(str(path), {k: str(v) for k, v in options.items()}, load_config())
    return src, [e for e in src if isinstance(e, RangeEvent)]


def _export(capture: Path, out: Path, spec_suffix: str = ""):
    return subprocess.run([sys.executable, "-m", "rosam", "export", f"capture:{capture}{spec_suffix}",
                           "--out", str(out)], capture_output=True, text=True, timeout=120)


def _vendor_frames() -> dict[str, bytes]:
    from tests.test_parsers_devices import frames
    return frames()


def _nlink_frame(mark: int, body: bytes) -> bytes:
    """A length-prefixed NLink frame (header, mark, uint16 length, body, sum checksum)."""
    n = 4 + len(body) + 1
    f = bytes([0x55, mark]) + struct.pack("<H", n) + body
    return f + bytes([sum(f) & 0xFF])


# -- defect 1: short DWM1001 captures whose ranges wait for a tag height

UNSET = b"DIST,2,AN0,1151,0.00,0.00,0.00,3.21,AN1,0CA8,0.00,0.00,0.00,4.56\r\n"  # anchors with no position
NO_HEIGHT = b"DIST,2,AN0,1151,5.00,8.00,2.25,6.44,AN1,0CA8,0.00,8.00,2.25,6.50\r\n"  # 2 anchors: no height fit
ODD_LAYOUT = b"DIST, 2, AN0, 11a1, 5.00, 8.00, 2.25, 6.44, AN1, 0ca8, 0.00, 8.00, 2.25, 6.50,\r\n"


@pytest.mark.parametrize("line,n", [(UNSET, 1), (UNSET, 3), (NO_HEIGHT, 1), (NO_HEIGHT, 2), (ODD_LAYOUT, 1)])
def test_short_dwm1001_captures_give_every_range(tmp_path, line, n):
    cap = tmp_path / "short.log"
    cap.write_bytes(b"dwm> lec\r\n" + line * n)
    src, ranges = _open(cap)
    assert src.device_format == "dwm1001" and len(ranges) == 2 * n
    assert src.problems.counts["dwm1001: range not projected"] == 2 * n  # said, not silent
    r = _export(cap, tmp_path / "log.jsonl")
    assert r.returncode == 0, r.stderr
    assert "no range read" not in r.stderr


def test_a_long_capture_of_held_ranges_is_detected_and_read_whole(tmp_path):
    cap = tmp_path / "long.log"
    cap.write_bytes(NO_HEIGHT * 1000)  # 66 kB, 2000 ranges, the height never known
    assert len(cap.read_bytes()) > 65536
    src, ranges = _open(cap)
    assert src.device_format == "dwm1001" and len(ranges) == 2000
    _, given = _open(cap, format="dwm1001", tag_height=1)
    assert len(given) == 2000


# -- defect 2: notices are not errors when the format is sniffed

def test_linktrack_mixing_node_frames_without_ranges_is_detected(tmp_path):
    f = _vendor_frames()
    node0 = _nlink_frame(0x02, bytes([2, 1, 0, 0, 0, 0, 0]))  # role, id, reserved, no nodes
    node1 = _nlink_frame(0x03, bytes([2, 1]) + bytes(40))  # a position frame: no tag-anchor ranges
    stream = (f["Tag_Frame0"] + node0 + node1 + f["Node_Frame2"]) * 2
    assert best_format([(0.0, stream)], LiveConfig(), final=True) == "nlink"
    cap = tmp_path / "mixed.bin"
    cap.write_bytes(stream)
    src, ranges = _open(cap)
    assert src.device_format == "nlink" and len(ranges) == 16
    assert src.problems.counts["nlink: frame without ranges"] == 4


def test_linktrack_with_one_bad_checksum_is_detected(tmp_path):
    f = _vendor_frames()["Tag_Frame0"]
    bad = bytearray(f)
    bad[30] ^= 0x5A
    cap = tmp_path / "one_bad.bin"
    cap.write_bytes(f + bytes(bad) + f)
    src, ranges = _open(cap)
    assert src.device_format == "nlink" and len(ranges) == 8
    assert src.problems.counts["nlink: bad checksum"] == 1


def test_clamped_near_ranges_do_not_count_against_the_format():
    lines = b"from: 1786\t Range: -0.05 m\t RX power: -70.10 dBm\r\n" * 3
    assert best_format([(0.0, lines)], LiveConfig(), final=True) == "makerfabs"


# -- defect 3: lines ended by CR alone

def test_cr_only_line_ends_are_lines(tmp_path):
    text = (FIX / "dwm1001_minicom_lec.log").read_bytes().replace(b"\r\n", b"\r")
    assert b"\n" not in text
    cap = tmp_path / "cr.log"
    cap.write_bytes(text)
    src, ranges = _open(cap)
    _, crlf = _open(FIX / "dwm1001_minicom_lec.log")
    assert src.device_format == "dwm1001" and [(e.anchor, e.range) for e in ranges] == [
        (e.anchor, e.range) for e in crlf]
    trek = b"mc 0f 00000663 000005a3 00000512 000004cb 095f c1 00024c24 a0:0\r" * 3
    p = make_parser("trek1000")
    assert len(p.feed(trek[:40], 0.0) + p.feed(trek[40:], 1.0)) == 12


# -- defect 5: a negative range is a near range only within the antenna delay

def test_dw1000ranging_far_negative_ranges_are_dropped_and_counted():
    p = make_parser("makerfabs")
    ev = p.feed(b"from: 1786\t Range: -95.30 m\t RX power: -93.22 dBm\r\n"
                b"from: 1786\t Range: -106.99 m\t RX power: -94.01 dBm\r\n"
                b"from: 1786\t Range: -27.71 m\t RX power: -92.50 dBm\r\n"
                b"from: 1786\t Range: -0.07 m\t RX power: -70.10 dBm\r\n", 1.0)
    assert [(e.anchor, e.range) for e in ev] == [("1786", 0.0)]
    assert p.problems.counts["makerfabs: negative range dropped"] == 3
    assert p.problems.counts["makerfabs: negative range clamped to 0"] == 1


def test_dwm1001_near_negative_is_clamped_far_negative_dropped():
    p = make_parser("dwm1001", LiveConfig(tag_height=2.25))
    ev = p.feed(b"DIST,2,AN0,1151,5.00,8.00,2.25,-0.12,AN1,0CA8,0.00,8.00,2.25,-5.00\r\n", 1.0)
    assert [(e.anchor, e.range) for e in ev] == [("1151", 0.0)]
    assert p.problems.counts["dwm1001: negative range dropped"] == 1
    assert p.problems.counts["dwm1001: negative range clamped to 0"] == 1


# -- defect 6: the TREK1000 build with RX power and 8 anchors

TREK8_RXP = (b"mc ff 000003e8 000007d0 00000bb8 00000fa0 00001388 00001770 00001b58 00001f40 0a5c 1f 00024c24 a0:0"
             b" -81.25 -79.50 -80.00 -82.75 -78.25 -83.00 -80.50 -81.00\r\n")


def test_trek1000_8_anchor_build_with_rx_power_per_anchor():
    p = make_parser("trek1000")
    ev = p.feed(TREK8_RXP * 2, 1.0)
    assert [(e.anchor, e.range) for e in ev[:8]] == [(str(i), float(i + 1)) for i in range(8)]
    assert [e.signal.rx_dbm for e in ev[:8]] == [-81.25, -79.5, -80.0, -82.75, -78.25, -83.0, -80.5, -81.0]
    assert not p.problems
    one = make_parser("trek1000").feed(TREK8_RXP.replace(b" -79.50 -80.00 -82.75 -78.25 -83.00 -80.50 -81.00", b"dBm"), 1.0)
    assert len(one) == 8 and {e.signal.rx_dbm for e in one} == {-81.25}  # one figure for the report
    assert best_format([(0.0, TREK8_RXP * 3)], LiveConfig(), final=True) == "trek1000"


# -- defect 4: an NLink frame whose layout is not today's is refused, not misread

def _old_anchor_frame0() -> bytes:
    """An Anchor_Frame0 of another layout (older firmware: NLink V1.2) that passes the header,
    length and tail checks; read with today's layout its first slot's distances are the
    issue's 650.24 m, 509.45 m and 0.13 m."""
    f = bytearray(_vendor_frames()["Anchor_Frame0"])
    o = 2  # slot 0
    struct.pack_into("<8H", f, o + 11, 65024, 50945, 13, 0, 0, 0, 0, 0)
    return bytes(f)


def test_nlink_anchor_frame0_of_another_layout_is_refused_loudly(tmp_path):
    old = _old_anchor_frame0()
    p = make_parser("nlink")
    assert p.feed(old, 1.0) == []
    assert p.problems.counts["nlink: frame of unknown layout"] == 1
    cap = tmp_path / "old.bin"
    cap.write_bytes(old * 3)
    r = _export(cap, tmp_path / "log.jsonl", "?format=nlink")
    assert r.returncode == 2 and "no range read as nlink" in r.stderr and "Traceback" not in r.stderr
    # today's frames around it are read as before
    good = _vendor_frames()["Anchor_Frame0"]
    p = make_parser("nlink")
    assert len(p.feed(good + old + good, 1.0)) == 16


@pytest.mark.parametrize("name,offset,value", [
    ("Tag_Frame0", 22, (600_000).to_bytes(3, "little")),  # a 600 m range: beyond LinkTrack's span
    ("Tag_Frame0", 3, b"\x09"),  # no such role
    ("Anchor_Frame0", 3, b"\x01"),  # a slot of an anchor's report of tags that is not a tag
    ("Anchor_Frame0", 894, b"\x02"),  # a tag does not send the anchors' frame
])
def test_nlink_implausible_fields_refuse_the_frame(name, offset, value):
    f = bytearray(_vendor_frames()[name])
    f[offset:offset + len(value)] = value
    if name != "Anchor_Frame0":
        f[-1] = sum(f[:-1]) & 0xFF  # a valid checksum: only the layout check can refuse it
    p = make_parser("nlink")
    assert p.feed(bytes(f), 1.0) == []
    assert p.problems.counts["nlink: frame of unknown layout"] == 1


def test_nlink_node_frames_keep_first_path_and_total_power():
    ev = make_parser("nlink").feed(_vendor_frames()["Node_Frame2"], 1.0)
    # the vendor's own test expects fp_rssi -88.5 / -90 and rx_rssi -79.5 for these nodes
    assert ev[0].signal == Signal(rx_dbm=-79.5, fp_dbm=-88.5) and ev[1].signal.fp_dbm == -90.0


def test_dwm1001_keeps_the_quality_factor_of_each_range():
    line = (b"DIST,2;[AN0,C584,160,0,-1510]=[3176,100];[AN1,8287,-2700,0,1340]=[2801,87];"
            b"POS=[502,827,803,58];\r\n")
    ev = make_parser("dwm1001").feed(line, 1.0)
    assert [e.signal.quality for e in ev] == [100, 87]
    from rosam.live.formats import dwm1001_tlv
    resp = dwm1001_tlv.encode(0, {"1151": 3.0}, {"1151": (5.0, 8.0, 2.25)}, tag=(1.0, 2.0, 0.5))
    (e,) = make_parser("dwm1001-tlv").feed(resp, 1.0)
    assert e.signal == Signal(quality=100)
