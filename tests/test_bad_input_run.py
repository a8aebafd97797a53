"""Issue 12, the run itself: an estimator that raises, one that stalls, Ctrl-C half-way, the
stream hash and the realtime factor, anchors that claim too much. Estimators here are small
fakes registered under a name, so each failure is made on purpose and must be reported."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from rosam.cli import main as cli_main
from rosam.config import load_config
from rosam.core.estimator import Estimate
from rosam.core.events import OdometryEvent, RangeEvent, event_key
from rosam.core.source import Source, SourceMeta
from rosam.deadreckoning import DeadReckoning
from rosam.estimators import ESTIMATORS
from rosam.pipeline import add_stream_hash, run_pipeline
from rosam.runner import run_estimators

SIM = "sim?duration_s=10"


class Broken(DeadReckoning):
    """Raises on every 100th event and in finish()."""

    name = "broken"

    def __init__(self, *a):
        super().__init__(*a)
        self.n = 0

    def process(self, event):
        self.n += 1
        if self.n % 100 == 0:
            raise IndexError("array index out of range")
        super().process(event)

    def finish(self):
        raise KeyError("x0")


class Stalling(DeadReckoning):
    """One process() call takes 2 s, the rest microseconds (a loaded machine stalls them by far less)."""

    name = "stalling"

    def __init__(self, *a):
        super().__init__(*a)
        self.n = 0

    def process(self, event):
        self.n += 1
        if self.n == 50:
            time.sleep(2.0)
        super().process(event)


class SlowEstimate(DeadReckoning):
    name = "slowestimate"

    def estimate(self):
        time.sleep(0.002)
        return super().estimate()


class Overconfident(DeadReckoning):
    """Claims anchor 0 at 50 m from the truth with a sigma of 1 m."""

    name = "overconfident"

    def estimate(self):
        est = super().estimate()
        if est is None:
            return None
        from rosam.core.estimator import AnchorEstimate

        return Estimate(t=est.t, pose=est.pose, anchors={"0": AnchorEstimate(np.array([50.0, 0.0]), np.eye(2))})


@pytest.fixture
def fakes(monkeypatch):
    for cls in (Broken, Stalling, SlowEstimate, Overconfident):
        monkeypatch.setitem(ESTIMATORS, cls.name, (__name__, cls.__name__, "deadreckoning", cls.__doc__ or ""))


def _run(capsys, *args):
    rc = cli_main([*map(str, args)])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return rc, out.out, out.err


def test_internal_errors_are_counted_shown_and_in_metrics(capsys, tmp_path, fakes):
    rc, _, err = _run(capsys, "run", SIM, "-e", "broken,deadreckoning", "--out", tmp_path, "--no-progress")
    assert rc == 2  # results written, but an estimator failed: not a clean run
    assert "broken:" in err and "internal error(s)" in err and "IndexError" in err
    m = json.loads((tmp_path / "metrics.json").read_text())["estimators"]
    n_events = json.loads((tmp_path / "metrics.json").read_text())["events"]
    assert m["broken"]["internal_errors"] == n_events // 100 + 1  # every 100th event, and finish()
    assert any("finish: KeyError" in e for e in m["broken"]["error_messages"])
    assert m["deadreckoning"]["internal_errors"] == 0 and m["deadreckoning"]["ate_final_m"] < 0.2


def test_a_stall_is_flagged_beside_p99(capsys, tmp_path, fakes):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[run]\nstall_s = 1.0\n")
    rc, out, err = _run(capsys, "run", SIM, "-e", "stalling", "--config", cfg, "--out", tmp_path / "o", "--no-progress")
    assert rc == 0, err
    assert "max ms" in out and "STALL" in out
    assert "1 process() call(s) over run.stall_s" in err and "hides it" in err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["estimators"]["stalling"]
    assert m["stalls"] == 1 and m["latency_ms"]["max"] >= 2000 and m["latency_ms"]["p99"] < 1000


def test_overconfident_anchor_is_warned(capsys, tmp_path, fakes):
    rc, _, err = _run(capsys, "run", SIM, "-e", "overconfident", "--out", tmp_path, "--no-progress")
    assert rc == 0
    assert "over-confident" in err and "anchor 0" in err
    m = json.loads((tmp_path / "metrics.json").read_text())["estimators"]["overconfident"]
    assert m["anchors_overconfident"] == ["0"]


def test_realtime_factor_includes_the_estimate_calls(fakes):
    config = load_config(None)
    res = run_pipeline(SIM, ["slowestimate", "deadreckoning"], config, refine=False, progress=False)
    runs = res.result.runs
    n_online = len(runs["slowestimate"].online)
    assert runs["slowestimate"].wall_s >= 0.002 * n_online  # every estimate() after an odometry event
    assert sum(runs["slowestimate"].latencies_s) < 0.5 * runs["slowestimate"].wall_s  # latency: process only


class _Interrupting(Source):
    """A finite source whose reading is interrupted by Ctrl-C after ``n`` events."""

    def __init__(self, inner: Source, n: int):
        super().__init__(inner.meta)
        self.inner, self.n = inner, n

    def __iter__(self):
        for i, ev in enumerate(self.inner):
            if i == self.n:
                raise KeyboardInterrupt
            yield ev


def test_ctrl_c_keeps_what_was_finished(tmp_path, capsys):
    from rosam.pipeline import report_problems
    from rosam.sources import open_source

    config = load_config(None)
    src = _Interrupting(open_source("sim?duration_s=60", config), 2000)
    res = run_pipeline(src, ["rosam", "deadreckoning"], config, out=tmp_path / "o", progress=False)
    assert res.interrupted and res.result.n_events == 2000
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["interrupted"] is True and m["events"] == 2000
    assert m["estimators"]["rosam"]["ate_final_m"] < 0.2
    assert m["estimators"]["rosam"]["ate_refined_m"] is None  # no refine after Ctrl-C
    assert (tmp_path / "o" / "trajectory_rosam.tum").stat().st_size > 0
    assert report_problems(res) == 130
    assert "interrupted after" in capsys.readouterr().err


def test_stream_hash_is_each_estimators_own():
    """Each hash is of the events that estimator was handed (so a runner that fed one
    estimator differently would show it), and compare's flag reads the hashes."""
    config = load_config(None)
    from rosam.sources import open_source

    src = open_source(SIM, config)
    received = {"a": [], "b": []}

    class Spy(DeadReckoning):
        def __init__(self, key):
            super().__init__()
            self.key = key

        def process(self, event):
            received[self.key].append(event_key(event))
            super().process(event)

    res = run_estimators(src, {"a": Spy("a"), "b": Spy("b")})
    import hashlib

    for k in ("a", "b"):
        h = hashlib.sha256()
        for key in received[k]:
            h.update(key.encode())
        assert res.runs[k].stream_hash == h.hexdigest()
    res.runs["b"].stream_hash = "0" * 64  # as if b had been fed another stream
    m = add_stream_hash({"estimators": {"a": {}, "b": {}}}, res)
    assert m["stream_identical"] is False and m["stream_hash"] is None


def test_compare_writes_metrics_once_with_the_report(tmp_path, monkeypatch, capsys):
    """The pipeline orchestrates (results folder staged, metrics.json written once), the
    report only renders into the folder being written."""
    import rosam.results as results

    writes = []
    real = results.write_json
    monkeypatch.setattr(results, "write_json", lambda p, o: (writes.append(p.name), real(p, o))[1])
    rc = cli_main(["compare", SIM, "-e", "deadreckoning", "--out", str(tmp_path / "c"), "--no-progress", "--no-rrd"])
    assert rc == 0
    assert writes.count("metrics.json") == 1
    assert {"metrics.json", "report.md", "report.png"} <= {p.name for p in (tmp_path / "c").iterdir()}


def test_a_source_without_events_in_python(tmp_path):
    from rosam.core.errors import SourceError

    empty = Source(SourceMeta("empty"), [])
    with pytest.raises(SourceError, match="no usable events"):
        run_pipeline(empty, ["deadreckoning"], load_config(None), out=tmp_path / "o")
    assert not (tmp_path / "o").exists() and list(tmp_path.iterdir()) == []


def test_validator_kinds():
    from rosam.core.source import Problems
    from rosam.core.stream import checked_events

    evs = [OdometryEvent.unicycle(0.0, 0.1, 0.0), RangeEvent(0.1, "", 3.0), RangeEvent(0.2, "A", "4.2"),
           RangeEvent(0.3, "A", True), RangeEvent(0.4, "A", -1.0), RangeEvent(0.5, "A", 2e4),
           OdometryEvent.unicycle(0.6, 1e3, 0.0), OdometryEvent.unicycle(0.7, 0.1, 100.0), RangeEvent(1e12, "A", 1.0),
           RangeEvent(0.8, "A", 1.0, sigma=-1.0), RangeEvent(0.8, "A", 1.0, sigma=-1.0)]
    p = Problems()
    out = list(checked_events(evs, p))
    assert out == [OdometryEvent.unicycle(0.0, 0.1, 0.0), RangeEvent(0.8, "A", 1.0)]
    assert p.as_dict() == {"invalid anchor id": 1, "invalid range": 3, "implausible range": 1,
                           "implausible odometry": 2, "implausible time": 1, "invalid range sigma": 1,
                           "duplicate event": 1}


def test_negative_simulated_ranges_are_dropped_like_logged_ones(capsys, tmp_path):
    from rosam.cli import main as cli_main

    rc = cli_main(["run", "sim:oneanchor?seed=0&duration_s=100", "-e", "deadreckoning", "--no-progress",
                   "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 0 and "invalid range" in err and "dropped range -" in err
