"""Signal quality on range events: optional, with a default, so every existing caller is
unchanged; carried through rosam's log (v2, the key written only when present)."""
from __future__ import annotations

import io
import json

from rosam.core.events import RangeEvent, Signal, event_key
from rosam.core.source import Problems, Source, SourceMeta
from rosam.core.stream import checked_events
from rosam.sources.logfile import event_from_json, event_to_json, write_log


def test_a_range_without_signal_is_what_it_was():
    e = RangeEvent(1.0, "A", 2.0)
    assert e.signal is None and event_key(e) == "R 1.0 A 2.0 None"
    assert event_to_json(e) == {"type": "range", "t": 1.0, "anchor": "A", "range": 2.0, "sigma": None}


def test_signal_round_trips_through_the_log():
    e = RangeEvent(1.0, "A", 2.0, signal=Signal(rx_dbm=-80.5, fp_dbm=-88.25, quality=90.0, nlos=False))
    rec = json.loads(json.dumps(event_to_json(e)))
    assert rec["signal"] == {"rx_dbm": -80.5, "fp_dbm": -88.25, "quality": 90.0, "nlos": False}
    assert event_from_json(rec) == e
    assert event_from_json({**rec, "signal": {"rx_dbm": -70}}).signal == Signal(rx_dbm=-70.0)
    assert "signal=" in event_key(e)  # a stream with signals hashes differently from one without


def test_malformed_signal_is_a_malformed_record():
    import pytest
    for bad in ({"rx": 1}, {"rx_dbm": "x"}, [1], {"nlos": 1}):
        with pytest.raises((ValueError, TypeError)):
            event_from_json({"type": "range", "t": 1.0, "anchor": "A", "range": 2.0, "signal": bad})


def test_the_stream_guard_keeps_the_signal_when_it_drops_a_bad_sigma():
    e = RangeEvent(1.0, "A", 2.0, sigma=-1.0, robot="3", signal=Signal(rx_dbm=-80.0))
    (out,) = list(checked_events([e], Problems()))
    assert out.sigma is None and out.robot == "3" and out.signal == Signal(rx_dbm=-80.0)


def test_write_log_writes_signals():
    class S(Source):
        def __iter__(self):
            return iter([RangeEvent(0.5, "A", 2.0, signal=Signal(quality=55.0)), RangeEvent(0.6, "A", 2.1)])
    out = io.StringIO()
    write_log(S(SourceMeta(name="s")), out)
    lines = [json.loads(x) for x in out.getvalue().splitlines()[1:]]
    assert lines[0]["signal"] == {"quality": 55.0} and "signal" not in lines[1]


def test_signal_stays_through_export_of_a_device_capture_and_read_back(tmp_path):
    """End to end: a device capture's signal quality (LinkTrack Node_Frame2 fp/rx power, the
    TREK1000 RX-power build's power) goes into `rosam export`'s log and comes back on read."""
    import subprocess
    import sys
    from rosam.live.formats import make_parser
    from tests.test_parsers_devices import frames
    from tests.test_parsers_second_pass import TREK8_REAL
    for name, data, fmt in [("nlink.bin", frames()["Node_Frame2"] * 3, "nlink"), ("trek.log", TREK8_REAL * 3, "trek1000")]:
        cap, out = tmp_path / name, tmp_path / f"{name}.jsonl"
        cap.write_bytes(data)
        r = subprocess.run([sys.executable, "-m", "rosam", "export", f"capture:{cap}?format={fmt}", "--out", str(out)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        back = [event_from_json(json.loads(line)) for line in out.read_text().splitlines()[1:]]
        got = [(e.anchor, e.signal) for e in back if isinstance(e, RangeEvent)]
        want = [(e.anchor, e.signal) for e in make_parser(fmt).feed(data, 0.0)]
        assert got == want and all(s is not None for _, s in got), name
