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


# The one RX-power build whose source was found (rosam/live/formats/trek1000.py): SOS flag in the
# mask's place, -1 for an anchor without a range, the RX power as %04x of -(dBm x 100)
TREK8_REAL = (b"mc 00 000003e8 000007d0 ffffffff 00000fa0 00001388 ffffffff ffffffff 00001f40 0a5c 1f 00024c24"
              b" t3:0 1fbd\r\n")


def test_trek1000_rx_power_build_as_its_firmware_prints_it():
    p = make_parser("trek1000")
    ev = p.feed(TREK8_REAL * 2, 1.0)
    assert [(e.robot, e.anchor, e.range) for e in ev[:5]] == [
        ("3", "0", 1.0), ("3", "1", 2.0), ("3", "3", 4.0), ("3", "4", 5.0), ("3", "7", 8.0)]
    assert {e.signal.rx_dbm for e in ev} == {-81.25} and len(ev) == 10
    assert not p.problems  # -1 is this build's "no range", not an error
    four = make_parser("trek1000").feed(b"mc 01 000004ec ffffffff 0000087e 00000000 6cc0 0a 00a0642b a0:2 2114\r\n", 1.0)
    assert [(e.anchor, e.range, e.signal.rx_dbm) for e in four] == [("0", 1.26, -84.68), ("2", 2.174, -84.68),
                                                                  ("3", 0.0, -84.68)]  # SOS 01 is no mask
    assert best_format([(0.0, TREK8_REAL * 3)], LiveConfig(), final=True) == "trek1000"


# -- defect 4: an NLink frame whose layout is not today's is refused, not misread

def _old_anchor_frame0() -> bytes:
    """An Anchor_Frame0 of no known layout that passes the header, length and tail checks:
    today's slot roles with the distances today's layout reads from the real NLink V1.2 frame
    (650.24 m, 509.45 m, 0.13 m; tests/test_nlink_v12.py reads that frame right)."""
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


# -- Qorvo DWM3001CDK: FiRa notifications (CLI firmware) and QANI JSON blocks

NTF_MULTI = (b"SESSION_INFO_NTF: {session_handle=1, sequence_number=5, block_index=5, n_measurements=3\r\n"
             b' [mac_address=0x0001, status="SUCCESS", distance[cm]=152, nlos=0, RSSI=-72.5];\r\n'
             b' [mac_address=0x0002, status="RX_TIMEOUT"];\r\n'
             b' [mac_address=0x0003, status="SUCCESS", distance[cm]=-12]}\r\n')
NTF_ONE = (b'SESSION_INFO_NTF: {session_handle=1, sequence_number=6, block_index=6, n_measurements=1 '
           b'[mac_address=0x0001, status="SUCCESS", distance[cm]=149]}\r\n')
QANI = (b'{"Block":941, "results":[{"Addr":"0x0001","Status":"Ok","D_cm":39,"LPDoA_deg":0.00,"LAoA_deg":0.00,'
        b'"LFoM":0,"RAoA_deg":0.00,"CFO_100ppm":615},{"Addr":"0x0002","Status":"Err"}]}\r\n')
QANI_MULTI = (b'{"Block":942,\r\n "results":[\r\n  {"Addr":"0x0002","Status":"Ok","D_cm":244}\r\n ]\r\n}\r\n')
BANNER = (b"DWM3001CDK - DW3_QM33_SDK - FreeRTOS\r\nINITF -MULTI -ADDR=0 -PADDR=[1,2,3]\r\n"
          b"FiRa Session Parameters: {\r\nSESSION_ID: 42,\r\nCHANNEL_NUMBER: 9,\r\n}\r\nOK\r\n"
          b'SESSION_STATUS_NTF: {state="ACTIVE", reason="State change with session management commands"}\r\n')


def test_dwm3001_fira_notifications_multi_and_one_line():
    p = make_parser("dwm3001")
    stream = BANNER + NTF_MULTI + NTF_ONE
    ev = [e for i in range(0, len(stream), 9) for e in p.feed(stream[i:i + 9], float(i))]
    assert [(e.anchor, e.range) for e in ev] == [("0001", 1.52), ("0003", 0.0), ("0001", 1.49)]
    assert ev[0].signal == Signal(rx_dbm=-72.5, nlos=False)
    assert p.problems.counts["dwm3001: measurement failed"] == 1  # the timeout: counted, no range
    assert p.problems.counts["dwm3001: negative range clamped to 0"] == 1
    assert "dwm3001: broken line" not in p.problems.counts


def test_dwm3001_qani_json_blocks_and_their_error_status():
    p = make_parser("dwm3001")
    ev = p.feed(QANI + QANI_MULTI, 1.0)
    assert [(e.anchor, e.range) for e in ev] == [("0001", 0.39), ("0002", 2.44)]
    assert p.problems.counts["dwm3001: measurement failed"] == 1  # the Err result
    assert "dwm3001: broken line" not in p.problems.counts


def test_dwm3001_broken_notifications_are_counted():
    p = make_parser("dwm3001")
    cut = NTF_MULTI.split(b"\r\n")[0] + b"\r\n"  # a header whose blocks never came
    ev = p.feed(cut + NTF_ONE + NTF_ONE.replace(b"n_measurements=1", b"n_measurements=2")
                + b'{"Block":"x"}\r\n', 1.0)
    assert [e.range for e in ev] == [1.49]
    assert p.problems.counts["dwm3001: broken line"] == 3


def test_dwm3001_capture_is_found_by_itself(tmp_path):
    cap = tmp_path / "dwm3001.log"
    cap.write_bytes(BANNER + (NTF_MULTI + NTF_ONE) * 3)
    src, ranges = _open(cap)
    assert src.device_format == "dwm3001" and len(ranges) == 9
    cap.write_bytes(QANI * 4)
    src, ranges = _open(cap)
    assert src.device_format == "dwm3001" and len(ranges) == 4


# -- Arduino IDE serial monitor timestamps, any line format

def test_arduino_ide_timestamp_prefix_on_any_line_format(tmp_path):
    stamp = b"14:02:31.518 -> "
    for fmt, text, n in [("makerfabs", b"from: 1786\t Range: 1.23 m\t RX power: -80.50 dBm\r\n", 1),
                         ("trek1000", b"mc 0f 00000663 000005a3 00000512 000004cb 095f c1 00024c24 a0:0\r\n", 4),
                         ("dwm1001", b"DIST,1,AN0,1151,5.00,8.00,2.25,6.44,POS,2.57,4.98,1.68,52\r\n", 1),
                         ("csv", b"1782,7.19\r\n", 1), ("dwm3001", NTF_ONE, 1)]:
        p = make_parser(fmt)
        assert len(p.feed(stamp + text, 0.0)) == n and not p.problems, fmt
        cap = tmp_path / f"{fmt}.log"
        cap.write_bytes((stamp + text) * 4)
        src, ranges = _open(cap)
        assert src.device_format == fmt and len(ranges) == 4 * n


# -- Makerfabs MaUWB DW3000 multi-anchor multi-tag reports

AT_RANGE = (b"AT+RANGE=tid:1,mask:05,seq:63,range:(120,0,30,0,0,0,0,0),"
            b"rssi:(-80.25,0.00,-77.93,0.00,0.00,0.00,0.00,0.00)\r\n"
            b"AT+RANGE=tid:2,mask:02,seq:64,range:(0,431,0,0,0,0,0,0),"
            b"rssi:(0.00,-85.10,0.00,0.00,0.00,0.00,0.00,0.00)\r\n")


def test_makerfabs_dw3000_multi_tag_reports():
    p = make_parser("makerfabs")
    ev = p.feed(b"AT+SETRPT=1\r\nOK\r\n" + AT_RANGE + b'{"id":3,"range":[0,53,423,0,0,0,0,0]}\r\n', 1.0)
    assert [(e.robot, e.anchor, e.range) for e in ev] == [
        ("1", "0", 1.2), ("1", "2", 0.3), ("2", "1", 4.31), ("3", "1", 0.53), ("3", "2", 4.23)]
    assert ev[1].signal == Signal(rx_dbm=-77.93) and ev[3].signal is None
    assert not p.problems
    p.feed(b"AT+RANGE=tid:1,mask:05,seq:63,range:(120,0,30),rssi:()\r\n", 1.0)
    assert p.problems.counts["makerfabs: broken line"] == 1
    assert best_format([(0.0, AT_RANGE * 2)], LiveConfig(), final=True) == "makerfabs"
