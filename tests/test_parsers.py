"""Device parsers: real-looking lines parse to the right ranges; random, truncated and spliced
input never raises, and bad lines are counted."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from rosam.core.events import OdometryEvent, RangeEvent, Signal
from rosam.live.config import LiveConfig
from rosam.live.formats import FORMATS, make_odometry_parser, make_parser
from rosam.live.formats import csv as csv_fmt, dwm1001, dwm1001_tlv, dwm3001, makerfabs, nlink, trek1000

DWM_LINE = (b"DIST,4,AN0,1151,5.00,8.00,2.25,6.44,AN1,0CA8,0.00,8.00,2.25,6.50,"
            b"AN2,111C,5.00,0.00,2.25,3.37,AN3,1150,0.00,0.00,2.25,3.43,POS,2.57,4.98,1.68,52\r\n")
TREK_LINE = b"mc 0f 00000663 000005a3 00000512 000004cb 095b c1 00024bed a0:0\r\n"
MAKER_LINE = b"from: 1786\t Range: 1.23 m\t RX power: -80.50 dBm\r\n"


def ranges(events):
    return {e.anchor: e.range for e in events if isinstance(e, RangeEvent)}


def test_csv_both_layouts_and_bad_lines():
    p = make_parser("csv")
    ev = p.feed(b"0,4.25\n12.5,3,1.5\r\nhello\n2,abc\n1,-3\n", 7.0)
    assert [(e.t, e.anchor, e.range) for e in ev] == [(7.0, "0", 4.25), (7.0, "3", 1.5)]
    assert p.problems.counts["csv: unknown line"] == 1
    assert p.problems.counts["csv: broken line"] == 2


def test_csv_keeps_partial_line_across_chunks():
    p = make_parser("csv")
    assert p.feed(b"0,4.", 1.0) == []
    ev = p.feed(b"5\n", 2.0)
    assert ev == [RangeEvent(2.0, "0", 4.5)]  # stamped when the line completed


def test_dwm1001_projects_by_height_and_announces_anchors():
    p = make_parser("dwm1001", LiveConfig(anchor_sigma=0.25))
    ev = p.feed(DWM_LINE, 1.0)
    r = ranges(ev)
    assert set(r) == {"1151", "0CA8", "111C", "1150"}
    dz = 2.25 - 1.68  # tag z from POS
    assert r["1151"] == pytest.approx(math.sqrt(6.44 ** 2 - dz ** 2))
    a = p.known_anchors["0CA8"]
    assert (a.x, a.y, a.sigma) == (0.0, 8.0, 0.25)


def test_dwm1001_config_tag_height_wins_and_short_range_dropped():
    p = make_parser("dwm1001", LiveConfig(tag_height=0.0))
    ev = p.feed(b"DIST,2,AN0,1151,5.00,8.00,3.00,5.00,AN1,0CA8,0,0,3.00,2.00\n", 1.0)
    assert ranges(ev) == {"1151": pytest.approx(4.0)}
    assert p.problems.counts["dwm1001: range below height difference"] == 1


def test_dwm1001_broken_groups_and_shell_lines_counted():
    p = make_parser("dwm1001")
    p.feed(b"dwm> lec\r\nDIST,3,AN0,1151,5.00\r\nDIST,1,AN0,XYZW,1,2,3,4\r\nDIST,x\r\n", 1.0)
    assert p.problems.counts["dwm1001: unknown line"] == 1  # the echoed command after the prompt
    assert p.problems.counts["dwm1001: broken anchor group"] == 2
    assert p.problems.counts["dwm1001: broken line"] == 1


def test_dwm1001_encode_roundtrip():
    anchors = {"1151": (5.0, 8.0, 2.25), "0CA8": (0.0, 8.0, 2.0)}
    line = dwm1001.encode(0.0, {"1151": 3.0, "0CA8": 4.0}, anchors, tag=(1.0, 2.0, 0.5))
    r = ranges(make_parser("dwm1001").feed(line, 0.0))
    assert r == {"1151": pytest.approx(3.0, abs=2e-3), "0CA8": pytest.approx(4.0, abs=2e-3)}


def test_trek1000_mask_and_hex_millimetres():
    p = make_parser("trek1000")
    ev = p.feed(TREK_LINE + b"mc 05 000003e8 ffffffff 000007d0 00000000 0002 01 00000000 t0:0\n"
                + b"ma 07 00000000 00000400 00000400 00000000 0001 01 00000000 a0:0\n", 1.0)
    assert ranges(ev[:4]) == {"0": 1.635, "1": 1.443, "2": 1.298, "3": 1.227}
    assert ranges(ev[4:]) == {"0": 1.0, "2": 2.0}
    assert not p.problems
    p.feed(b"mc 0f 0000zz63\n", 2.0)
    assert p.problems.counts["trek1000: broken line"] == 1


def test_makerfabs_range_lines_other_lines_ignored():
    p = make_parser("makerfabs")
    ev = p.feed(b"device added -> short:1786\r\n" + MAKER_LINE + b"from: 17\t Range: nan m\r\n", 1.0)
    assert ev == [RangeEvent(1.0, "1786", 1.23, signal=Signal(rx_dbm=-80.5))]
    assert p.problems.counts["makerfabs: broken line"] == 1
    assert "makerfabs: unknown line" not in p.problems.counts


def test_nlink_frame_checksum_and_resync():
    frame = nlink.encode(1.0, {"0": 1.5, "2": 12.345, "7": 0.25}, tag=(1.0, -2.0, 0.3))
    assert len(frame) == 128 and frame[:2] == b"\x55\x01"
    bad = bytearray(frame)
    bad[30] ^= 0xFF
    p = make_parser("nlink")
    ev = p.feed(b"\x00\x55" + bytes(bad) + frame[:10], 1.0) + p.feed(frame[10:], 2.0)
    assert [(e.t, e.anchor, e.range) for e in ev] == [(2.0, "0", 1.5), (2.0, "2", 12.345), (2.0, "7", 0.25)]
    assert p.problems.counts["nlink: bad checksum"] == 1


def test_odometry_odom_and_vel():
    p = make_odometry_parser(LiveConfig(odom_max_dt_s=1.0))
    ev = p.feed(b"ODOM,10.0,0.05,0.01\nVEL,10.0,1.0,0.5\nVEL,10.1,1.0,0.5\nVEL,15,1,1\nODOM,x,1,1\n", 3.0)
    assert ev[0] == OdometryEvent.unicycle(3.0, 0.05, 0.01)
    assert ev[1].t == 3.0 and ev[1].distance == pytest.approx(0.1) and ev[1].dheading == pytest.approx(0.05)
    assert len(ev) == 2
    assert p.problems.counts["odom: velocity interval skipped"] == 1
    assert p.problems.counts["odom: broken line"] == 1


SAMPLES = {
    "csv": csv_fmt.encode(0, {"0": 1.5, "1": 2.0}) + b"5.5,2,3.25\n",
    "dwm1001": DWM_LINE,
    "dwm1001-tlv": dwm1001_tlv.encode(0, {"1151": 3.0, "0CA8": 4.0}, {"1151": (5, 8, 2.25), "0CA8": (0, 8, 2.25)},
                                      tag=(1.0, 2.0, 0.5)),
    "dwm3001": dwm3001.encode(0, {"0001": 1.52, "0002": 3.07}, seq=5),
    "trek1000": TREK_LINE,
    "makerfabs": MAKER_LINE,
    "nlink": nlink.encode(0, {"0": 1.0, "1": 2.0, "3": 4.0}),
}


def _check(fmt, chunks):
    p = make_parser(fmt)
    for i, c in enumerate(chunks):
        for e in p.feed(c, float(i)):
            assert isinstance(e, RangeEvent) and e.t == float(i)
            assert math.isfinite(e.range) and e.range >= 0


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@settings(max_examples=150, deadline=None, derandomize=True)
@given(data=st.lists(st.binary(max_size=300), max_size=8))
def test_fuzz_random_bytes_never_raise(fmt, data):
    _check(fmt, data)


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@settings(max_examples=150, deadline=None, derandomize=True)
@given(cuts=st.lists(st.integers(0, 400), max_size=6), junk=st.binary(max_size=40), reps=st.integers(1, 4))
def test_fuzz_truncated_and_spliced_lines_never_raise(fmt, cuts, junk, reps):
    stream = SAMPLES[fmt] * reps
    pieces, last = [], 0
    for c in sorted(cuts):
        c = min(c, len(stream))
        pieces.append(stream[last:c])
        pieces.append(junk)  # splice garbage in at each cut (a lost or corrupted byte run)
        last = c
    pieces.append(stream[last:])
    _check(fmt, pieces)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(data=st.lists(st.binary(max_size=200), max_size=8))
def test_fuzz_odometry_never_raises(data):
    p = make_odometry_parser()
    for i, c in enumerate(data):
        for e in p.feed(c, float(i)):
            assert math.isfinite(e.distance) and math.isfinite(e.dheading)


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_clean_sample_parses_without_problems(fmt):
    p = make_parser(fmt)
    assert p.feed(SAMPLES[fmt], 0.0)
    assert not p.problems, p.problems.summary()
