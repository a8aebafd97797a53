"""Modules as people really have them: vendor test vectors, terminal captures, every output
mode, tags, unknown geometry, format sniffing, and the `capture:` source end to end.

Where each fixture came from: tests/fixtures/README.md (and the `#` lines of the hex file)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from rosam.core.events import RangeEvent
from rosam.core.source import Problems
from rosam.live.config import LiveConfig
from rosam.live.decoder import StreamDecoder
from rosam.live.formats import make_parser
from rosam.live.formats.height import estimate_tag_z
from rosam.live.formats.sniff import best_format

FIX = Path(__file__).parent / "fixtures"


def frames() -> dict[str, bytes]:
    """The vendor's frames from the hex fixture, by the name in the comment above each."""
    out, name, hexes = {}, None, []
    for line in (FIX / "nlink_vendor_vectors.hex").read_text().splitlines():
        if line.startswith("# ") and "(0x55" in line:
            if name:
                out[name] = bytes.fromhex(" ".join(hexes))
            name, hexes = line[2:].split(" ")[0], []
        elif line and not line.startswith("#"):
            hexes.append(line)
    out[name] = bytes.fromhex(" ".join(hexes))
    return out


def by_anchor(events):
    return {(e.robot, e.anchor): e.range for e in events if isinstance(e, RangeEvent)}


# -- Nooploop LinkTrack: the vendor's own vectors and the distances its test expects

EXPECTED = {
    "Tag_Frame0": {("1", str(i)): d for i, d in enumerate([3.125, 5.539, 6.861, 4.684])},
    "Node_Frame2": {("1", str(i)): d for i, d in enumerate([3.179, 5.548, 6.728, 4.651])},
    "Node_Frame3": {("1", str(i)): d for i, d in enumerate([2.85, 6.051, 7.304, 5.35])},
    "Node_Frame5": {("1", str(i)): d for i, d in enumerate([2.85, 6.051, 7.304, 5.35])},
    # four frames; the later values overwrite the earlier in by_anchor, as in the vendor's test
    "Node_Frame4": {**{("2", str(i)): d for i, d in enumerate([2.422, 1.729, 2.107, 1.762])},
                    **{("5", str(i)): d for i, d in enumerate([2.701, 1.429, 2.378, 1.33])}},
    "Anchor_Frame0": {**{("0", str(i)): d for i, d in enumerate([3.64, 3.34, 4.9, 4.93])},
                      **{("2", str(i)): d for i, d in enumerate([3.18, 2.98, 5.3, 5.31])}},
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_nlink_vendor_vectors_decode_to_the_vendor_distances(name):
    frame = frames()[name]
    whole = make_parser("nlink")
    assert by_anchor(whole.feed(frame, 1.0)) == pytest.approx(EXPECTED[name], abs=1e-3)
    assert not whole.problems, whole.problems.summary()
    chunked = make_parser("nlink")  # the same in 7-byte chunks: framing must not depend on them
    ev = [e for i in range(0, len(frame), 7) for e in chunked.feed(frame[i:i + 7], 2.0)]
    assert by_anchor(ev) == pytest.approx(EXPECTED[name], abs=1e-3) and not chunked.problems


def test_nlink_garbage_is_counted_once_per_run_whatever_the_chunking():
    f = frames()
    stream = b"\x01\x02\x55\x99junk" + f["Node_Frame3"] + b"\x55" + f["Tag_Frame0"]
    for step in (1, 5, len(stream)):
        p = make_parser("nlink")
        ev = [e for i in range(0, len(stream), step) for e in p.feed(stream[i:i + step], 0.0)]
        assert len(ev) == 8
        assert p.problems.counts == {"nlink: garbage bytes": 2}, (step, p.problems.summary())


def _export(capture: Path, out: Path, spec_suffix: str = ""):
    return subprocess.run([sys.executable, "-m", "rosam", "export", f"capture:{capture}{spec_suffix}",
                           "--out", str(out)], capture_output=True, text=True, timeout=120)


def _log_ranges(path: Path):
    recs = [json.loads(line) for line in path.read_text().splitlines()[1:]]
    return [(r["anchor"], r["range"]) for r in recs if r["type"] == "range"]


def test_export_of_a_linktrack_capture_gives_the_vendor_distances(tmp_path):
    f = frames()
    cap = tmp_path / "linktrack.bin"
    cap.write_bytes(f["Tag_Frame0"] + f["Node_Frame2"] + f["Node_Frame3"])  # all three from tag 1
    r = _export(cap, tmp_path / "log.jsonl")
    assert r.returncode == 0, r.stderr
    assert "device format nlink found" in r.stderr
    want = [(a, d) for name in ("Tag_Frame0", "Node_Frame2", "Node_Frame3")
            for (_, a), d in EXPECTED[name].items()]
    got = _log_ranges(tmp_path / "log.jsonl")
    assert [a for a, _ in got] == [a for a, _ in want]
    assert [d for _, d in got] == pytest.approx([d for _, d in want], abs=1e-3)


def test_export_with_a_tag_option_follows_that_tag(tmp_path):
    cap = tmp_path / "anchor.bin"
    cap.write_bytes(frames()["Anchor_Frame0"])
    r = _export(cap, tmp_path / "log.jsonl", "?tag=2")
    assert r.returncode == 0, r.stderr
    got = _log_ranges(tmp_path / "log.jsonl")
    assert [a for a, _ in got] == ["0", "1", "2", "3"]
    assert [d for _, d in got] == pytest.approx([3.18, 2.98, 5.3, 5.31])
    assert "ranges from another tag" in r.stderr  # tag 0's four ranges: counted, not silent


# -- DWM1001 terminal captures, every mode

def _capture_events(path: Path, fmt: str = "auto", **live):
    from rosam.config import load_config
    from rosam.replay import open_capture
    src = open_capture(str(path), {"format": fmt}, load_config())
    if live:
        import dataclasses
        src.live = dataclasses.replace(src.live, **live)
    return src, list(src)


def test_dwm1001_terminal_capture_all_but_one_dist_line_give_ranges():
    path = FIX / "dwm1001_minicom_lec.log"
    src, events = _capture_events(path)
    assert src.device_format == "dwm1001"
    dist_lines = path.read_bytes().count(b"DIST,")
    stamps = {e.t for e in events}  # one stamp per record that carried ranges
    assert len(stamps) >= dist_lines - 1 == 9
    # the garbled line lost its bad group only; 5431 sits at (0,0,0): not a known anchor
    assert {a.id for a in src.meta.known_anchors} == {"022E", "9280", "DCAE"}
    assert src.problems.counts["dwm1001: broken anchor group"] == 2
    # ranges to the unset anchor are used as measured and counted, never dropped silently
    assert src.problems.counts["dwm1001: range not projected"] == sum(e.anchor == "5431" for e in events)


def test_dwm1001_les_lines_give_their_ranges_projected_by_the_device_height():
    src, events = _capture_events(FIX / "dwm1001_minicom_les.log")
    assert len(events) == 12
    first = {e.anchor: e.range for e in events[:4]}
    dz = 0.0 - (-1.77)  # anchors at z 0, the module's est[] z
    assert first["022E"] == pytest.approx(math.sqrt(3.38 ** 2 - dz ** 2))
    assert first["5431"] == 9.01  # (0,0,0): its height is unknown, the range is kept as measured


def test_dwm3000_dist_lines_give_their_ranges():
    src, events = _capture_events(FIX / "makerfabs_dw3000.log")
    assert [(e.anchor, e.range) for e in events] == [("0", d) for d in (1.23, 1.25, 1.21, 1.24, 1.22)]
    assert [e.t for e in events] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])  # record k at k / 10 Hz


def test_a_capture_read_with_the_wrong_format_exits_2_naming_it(tmp_path):
    r = _export(FIX / "makerfabs_dw3000.log", tmp_path / "log.jsonl", "?format=trek1000")
    assert r.returncode == 2
    assert "no range read as trek1000" in r.stderr and "DIST: 1.23" in r.stderr
    assert r.stderr.count("\n") == 1  # one line, no traceback


def test_a_capture_of_nothing_known_exits_2_with_a_sample(tmp_path):
    cap = tmp_path / "noise.bin"
    cap.write_bytes(bytes(range(256)) * 4)
    r = _export(cap, tmp_path / "log.jsonl")
    assert r.returncode == 2 and "no known device format" in r.stderr and "begins" in r.stderr


def test_dwm1001_accelerometer_firmware_integer_millimetres():
    line = (b"DIST,4;[AN0,C584,160,0,-1510]=[1176,100];[AN1,8287,-2700,0,1340]=[2801,100];"
            b"[AN2,DA36,400,3250,790]=[2838,100];[AN3,9234,2910,-2984,550]=[3058,100];"
            b"POS=[502,827,803,58];ACC=[-512,768,9449];UWBLOCALTIME,38439537;\r\n")
    p = make_parser("dwm1001")
    ev = {e.anchor: e.range for e in p.feed(line, 1.0)}
    assert ev["8287"] == pytest.approx(math.sqrt(2.801 ** 2 - (1.340 - 0.803) ** 2))
    assert p.known_anchors["C584"].x == pytest.approx(0.16)
    # AN0 is 2.3 m below the tag and 1.18 m away: impossible, so dropped, and counted
    assert "C584" not in ev and p.problems.counts["dwm1001: range below height difference"] == 1


def test_dwm1001_pos_without_quality_and_lep_lines():
    p = make_parser("dwm1001")
    ev = p.feed(b"POS,1.00,2.00,0.50\r\nDIST,1,AN0,1151,5.00,8.00,2.50,3.00,POS,1.0,2.0,0.50\r\n", 1.0)
    assert [e.range for e in ev] == pytest.approx([math.sqrt(9 - 4)])
    assert not p.problems


def test_unknown_tag_height_is_estimated_never_zero():
    # Anchors at 2.5 m, tag truly at 0.4 m; no POS, no --tag-height.
    anchors = {"1A00": (0, 0), "1A01": (6, 0), "1A02": (6, 5), "1A03": (0, 5)}
    tag = (2.0, 1.5, 0.4)
    parts = ["DIST,4"]
    for i, (a, (x, y)) in enumerate(anchors.items()):
        r = math.dist((x, y, 2.5), tag)
        parts.append(f"AN{i},{a},{x:.2f},{y:.2f},2.50,{r:.3f}")
    p = make_parser("dwm1001")
    ev = p.feed((",".join(parts) + "\r\n").encode(), 1.0)
    assert p.height.value() == pytest.approx(0.4, abs=0.02)
    for e in ev:
        assert e.range == pytest.approx(math.dist(anchors[e.anchor], tag[:2]), abs=0.02)


def test_ranges_wait_for_a_height_and_none_is_lost_at_the_end():
    # Two known anchors only: no estimate; the ranges are held, then passed on as measured.
    p = make_parser("dwm1001")
    line = b"DIST,2,AN0,1151,5.00,8.00,2.25,6.44,AN1,0CA8,0.00,8.00,2.25,6.50\r\n"
    assert p.feed(line * 3, 1.0) == []
    out = p.finish()
    assert len(out) == 6 and p.problems.counts["dwm1001: range not projected"] == 6


def test_height_estimate_from_below_and_refusal_of_bad_fits():
    import numpy as np
    a = np.array([[0, 0, 3, 0], [5, 0, 3, 0], [0, 5, 3, 0], [5, 5, 3, 0]], dtype=float)
    p = np.array([1.0, 2.0, 1.0])
    a[:, 3] = np.linalg.norm(a[:, :3] - p, axis=1)
    assert estimate_tag_z(a) == pytest.approx(1.0, abs=1e-6)
    a[:, 3] = [1.0, 30.0, 1.0, 30.0]  # no point has these ranges
    assert estimate_tag_z(a) is None


def test_dwm1001_tlv_response_and_resync():
    from rosam.live.formats import dwm1001_tlv
    anchors = {"1151": (5.0, 8.0, 2.25), "0CA8": (0.0, 8.0, 2.25), "111C": (5.0, 0.0, 2.25)}
    resp = dwm1001_tlv.encode(0, {"1151": 3.0, "0CA8": 4.0, "111C": 5.0}, anchors, tag=(1.0, 2.0, 0.5))
    assert resp[:5] == b"\x40\x01\x00\x41\x0d" and resp[18] == 0x49 and resp[19] == 1 + 20 * 3
    p = make_parser("dwm1001-tlv")
    ev = p.feed(b"\x00\x00\x40\x01", 1.0) + p.feed(b"\x03" + resp[:9], 1.5) + p.feed(resp[9:], 2.0)
    assert {e.anchor: round(e.range, 2) for e in ev} == {"1151": 3.0, "0CA8": 4.0, "111C": 5.0}
    assert p.problems.counts["dwm1001-tlv: error response"] == 1


# -- TREK1000 and DW1000Ranging variants

def test_trek1000_variants_and_tags():
    p = make_parser("trek1000")
    ev = p.feed(b"mc 0f 00000663 000005a3 00000512 000004cb 095f c1 0 a0:0\r\n"  # 1-digit debug
                b"mc ff 00000001 00000002 00000003 00000004 00000005 00000006 00000007 000003e8 095f c1 00024c24"
                b" a1:0 -81.25\r\n", 1.0)  # 8-anchor build with RX power
    assert by_anchor(ev)[("0", "3")] == 1.227 and by_anchor(ev)[("1", "7")] == 1.0
    assert not p.problems


def test_decoder_keeps_every_tag_or_the_one_picked_and_counts_the_others():
    notes = []
    lines = (b"mc 03 000003e8 000007d0 00000000 00000000 0001 01 00000000 a0:0\r\n"
             b"mc 03 00000bb8 00000fa0 00000000 00000000 0001 01 00000000 a1:0\r\n") * 2
    every = StreamDecoder("trek1000", LiveConfig(), problems=Problems())
    assert [e.robot for e in every.decode(1.0, "uwb", lines)] == ["0", "0", "1", "1"] * 2
    assert not every.tags.others and list(every.tags.seen) == ["0", "1"]
    picked = StreamDecoder("trek1000", LiveConfig(tag="1"), problems=Problems(), notice=notes.append)
    assert [e.range for e in picked.decode(1.0, "uwb", lines)] == [3.0, 4.0, 3.0, 4.0]
    assert picked.tags.others == {"0": 4} and picked.problems.counts["ranges from another tag"] == 4
    assert any("ranges of tag 0 are left out: following tag 1" in n for n in notes)


def test_dw1000ranging_negative_range_is_clamped_and_counted():
    p = make_parser("makerfabs")
    ev = p.feed(b"from: 1786\t Range: -0.07 m\t RX power: -70.10 dBm\r\n", 1.0)
    assert [(e.anchor, e.range) for e in ev] == [("1786", 0.0)]
    assert p.problems.counts["makerfabs: negative range clamped to 0"] == 1


def test_esp32_id_comma_range_lines_are_csv():
    assert [(e.anchor, e.range) for e in make_parser("csv").feed(b"1782,7.19\r\n1783,3.50\r\n", 0.0)] == [
        ("1782", 7.19), ("1783", 3.5)]


# -- sniffing and the silence watch

SNIFF_SAMPLES = {
    "dwm1001": (FIX / "dwm1001_minicom_lec.log").read_bytes(),
    "makerfabs": (FIX / "makerfabs_dw3000.log").read_bytes(),
    "trek1000": b"mc 0f 00000663 000005a3 00000512 000004cb 095f c1 00024c24 a0:0\r\n" * 4,
    "csv": b"1782,7.19\r\n1783,3.50\r\n1784,2.25\r\n",
    "nlink": b"".join(frames().values()),
}


@pytest.mark.parametrize("fmt", sorted(SNIFF_SAMPLES))
def test_sniffing_finds_each_format(fmt):
    data = SNIFF_SAMPLES[fmt]
    assert best_format([(0.0, data)], LiveConfig(), final=True) == fmt
    notes = []
    auto = make_parser("auto", LiveConfig(), Problems(), notes.append)
    direct = make_parser(fmt, LiveConfig(tag_height=0.0))
    auto.config = direct.config = LiveConfig(tag_height=0.0)
    got = [e for i in range(0, len(data), 16) for e in auto.feed(data[i:i + 16], float(i))] + auto.finish()
    want = [e for i in range(0, len(data), 16) for e in direct.feed(data[i:i + 16], float(i))] + direct.finish()
    assert got == want and notes == [f"device format {fmt} found"]


def test_sniffing_reports_no_format_and_a_change_of_format_as_it_happens():
    notes = []
    p = make_parser("auto", LiveConfig(sniff_bytes=256), Problems(), notes.append)
    p.feed(bytes(range(1, 200)) * 2, 0.0)
    assert notes and "no known device format" in notes[0]
    notes.clear()
    trek = b"mc 0f 00000663 000005a3 00000512 000004cb 095f c1 00024c24 a0:0\r\n"
    for k in range(5):
        p.feed(trek, 1.0 + k)
    assert notes == ["device format trek1000 found"]
    for k in range(12):
        p.feed(b"from: 1786\t Range: 1.23 m\t RX power: -80.50 dBm\r\n", 10.0 + k)
    assert notes[-1] == "device format makerfabs found (was trek1000)"
    assert p.problems.counts["auto: format changed"] == 1


def test_silence_watch_reports_a_rangeless_stream_while_it_runs():
    notes = []
    dec = StreamDecoder("dwm1001", LiveConfig(silent_bytes=300), notice=notes.append)
    for k in range(60):  # 660 bytes: reported once, not per line
        dec.decode(float(k), "uwb", b"dwm> help\r\n")
    assert len(notes) == 1 and "no range in the last" in notes[0] and "read as dwm1001" in notes[0]


# -- hypothesis fuzzing of the new shapes (the per-format fuzz of test_parsers covers the rest)

SHAPES = {
    "dwm1001": [SNIFF_SAMPLES["dwm1001"], (FIX / "dwm1001_minicom_les.log").read_bytes(),
                b"DIST,4;[AN0,C584,160,0,-1510]=[1176,100];[AN1,8287,-2700,0,1340]=[2801,100];POS=[502,827,803,58];\r\n"],
    "nlink": list(frames().values()),
    "trek1000": [b"mc ff " + b"000003e8 " * 8 + b"095f c1 0 a3:0 -80.5\r\n"],
    "makerfabs": [SNIFF_SAMPLES["makerfabs"], b"from: 1786\t Range: -0.07 m\t RX power: -70.10 dBm\r\n"],
    "auto": list(SNIFF_SAMPLES.values()),
}
CASES = [(fmt, i) for fmt, shapes in SHAPES.items() for i in range(len(shapes))]


@pytest.mark.parametrize("fmt,i", CASES)
@settings(max_examples=60, deadline=None, derandomize=True)
@given(cuts=st.lists(st.integers(0, 2000), max_size=6), junk=st.binary(max_size=40), reps=st.integers(1, 3))
def test_fuzz_new_shapes_truncated_and_spliced_never_raise(fmt, i, cuts, junk, reps):
    stream = SHAPES[fmt][i] * reps
    pieces, last = [], 0
    for c in sorted(cuts):
        c = min(c, len(stream))
        pieces += [stream[last:c], junk]
        last = c
    pieces.append(stream[last:])
    p = make_parser(fmt)
    events = [e for k, c in enumerate(pieces) for e in p.feed(c, float(k))] + p.finish()
    for e in events:
        assert isinstance(e, RangeEvent) and math.isfinite(e.range) and e.range >= 0


@settings(max_examples=100, deadline=None, derandomize=True)
@given(data=st.lists(st.binary(max_size=300), max_size=8))
def test_fuzz_auto_random_bytes_never_raise(data):
    p = make_parser("auto", LiveConfig(sniff_bytes=128))
    for k, c in enumerate(data):
        for e in p.feed(c, float(k)):
            assert isinstance(e, RangeEvent) and math.isfinite(e.range)
    p.finish()


def test_tag_height_estimated_on_a_simulated_walk_without_pos():
    """sim:default ranges as DWM1001 `lec` lines with anchors at 2 m and the tag at 0.3 m, no
    POS field: the height comes from the ranges (0.08 m noise), and the planar ranges back."""
    from rosam.config import load_config
    from rosam.sources import open_source
    src = open_source("sim:default?duration_s=30", load_config())
    ids = {n: f"{0x1A00 + i:04X}" for i, n in enumerate(sorted(src.meta.ground_truth.anchors))}
    xy = {ids[n]: v for n, v in src.meta.ground_truth.anchors.items()}
    p, pending, sent, got = make_parser("dwm1001"), {}, [], []

    def line(rng):
        parts = [f"DIST,{len(rng)}"] + [f"AN{i},{a},{xy[a][0]:.2f},{xy[a][1]:.2f},2.00,{math.hypot(r, 1.7):.3f}"
                                        for i, (a, r) in enumerate(rng.items())]
        return (",".join(parts) + "\r\n").encode()

    for ev in src:
        if isinstance(ev, RangeEvent):
            if ids[ev.anchor] in pending:
                sent += list(pending.values())
                got += p.feed(line(pending), ev.t)
                pending = {}
            pending[ids[ev.anchor]] = ev.range
    got += p.finish()
    assert p.height.value() == pytest.approx(0.3, abs=0.08)
    assert len(got) == len(sent) and not p.problems  # none dropped, none left unprojected
    err = [g.range - s for g, s in zip(got, sent) if s > 2.0]
    assert abs(sum(err) / len(err)) < 0.02


def test_a_capture_keeps_every_tag_and_names_them(tmp_path):
    """Several tags in one capture (issue 23): every tag's ranges, each naming its tag, and the
    capture says which tags it holds; ?tag=ID keeps one, as before."""
    from rosam.config import load_config
    from rosam.replay import open_capture
    cap = tmp_path / "anchor.bin"
    cap.write_bytes(frames()["Anchor_Frame0"])
    src = open_capture(str(cap), {}, load_config())
    evs = list(src)
    by_tag = {t: [(e.anchor, e.range) for e in evs if e.robot == t] for t in src.meta.robots}
    assert sorted(src.meta.robots) == ["0", "2"] and len(evs) == 8 and not src.problems
    assert [a for a, _ in by_tag["2"]] == ["0", "1", "2", "3"]
    assert [d for _, d in by_tag["2"]] == pytest.approx([3.18, 2.98, 5.3, 5.31])
    one = open_capture(str(cap), {"tag": "2"}, load_config())
    assert [(e.anchor, e.range, e.robot) for e in one] == [(a, d, "2") for a, d in by_tag["2"]]
    assert one.meta.robots == [] and one.problems.counts["ranges from another tag"] == 4
    r = _export(cap, tmp_path / "log.jsonl")  # a capture of several tags is a log of several robots
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["version"] == 3 and {json.loads(x)["robot"] for x in lines[1:]} == {"0", "2"}
