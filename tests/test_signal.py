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
    e = RangeEvent(1.0, "A", 2.0, sigma=-1.0, tag="3", signal=Signal(rx_dbm=-80.0))
    (out,) = list(checked_events([e], Problems()))
    assert out.sigma is None and out.tag == "3" and out.signal == Signal(rx_dbm=-80.0)


def test_write_log_writes_signals():
    class S(Source):
        def __iter__(self):
            return iter([RangeEvent(0.5, "A", 2.0, signal=Signal(quality=55.0)), RangeEvent(0.6, "A", 2.1)])
    out = io.StringIO()
    write_log(S(SourceMeta(name="s")), out)
    lines = [json.loads(x) for x in out.getvalue().splitlines()[1:]]
    assert lines[0]["signal"] == {"quality": 55.0} and "signal" not in lines[1]
