"""A live (infinite) run's memory stays bounded (issue 25: RSS flat after warm-up), without
losing anything written at the end: counted in rows and samples held, never timed."""
from __future__ import annotations

import io
import os

import numpy as np
import pytest

import rosam.core.spill as spill_mod
from rosam.config import Config
from rosam.core.source import EstimatorContext, Problems
from rosam.core.spill import SpillRows
from rosam.estimators import make_estimator
from rosam.live.loop import EstimatorBank, LatencyRing, by_stamp
from rosam.sources import open_source


def test_spill_rows_keep_one_chunk_in_memory_and_read_back_every_row():
    rows = SpillRows(3, spill=True, chunk=7)
    want = np.arange(300.0).reshape(100, 3)
    for r in want:
        rows.append(r)
        assert rows.in_memory == 7
    assert len(rows) == 100
    np.testing.assert_array_equal(rows.array(), want)
    np.testing.assert_array_equal(rows.last(), want[-1])


def test_spill_rows_keep_their_rows_in_memory_when_the_disk_refuses(monkeypatch):
    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(spill_mod.tempfile, "TemporaryFile", full)
    rows = SpillRows(2, spill=True, chunk=5)
    want = np.arange(40.0).reshape(20, 2)
    for r in want:
        rows.append(r)
    np.testing.assert_array_equal(rows.array(), want)


def test_latency_ring_is_allocated_once_and_keeps_the_newest():
    ring = LatencyRing(10)
    for i in range(25):
        ring.append(float(i))
    assert len(ring) == 10 and ring._a.size == 10
    assert sorted(ring.values()) == list(map(float, range(15, 25)))


SMALL_CHUNK = 128  # rows in memory while spilling, in these tests: a short run spills many times


@pytest.fixture(autouse=True)
def small_chunk(monkeypatch):
    monkeypatch.setattr(spill_mod, "CHUNK", SMALL_CHUNK)


def _events(n_odometry_s: float = 60.0):
    src = open_source(f"sim:default?seed=3&duration_s={n_odometry_s:g}", Config())
    return src, list(src)


@pytest.mark.parametrize("name", ["rosam", "ekf"])
def test_live_final_trajectory_is_the_same_spilled_or_in_memory(name):
    # A live estimator's final-trajectory rows go to disk (more than one chunk here); the
    # trajectory read back at the end is bit for bit the one kept in memory.
    src, events = _events()
    out = {}
    for finite in (True, False):
        ctx = EstimatorContext(start_pose=src.meta.start_pose, known_anchors=tuple(src.meta.known_anchors),
                               finite=finite)
        est = make_estimator(name, Config(), ctx)
        for ev in events:
            est.process(ev)
        est.finish()
        out[finite] = est.final_trajectory()
    np.testing.assert_array_equal(out[True].t, out[False].t)
    np.testing.assert_array_equal(out[True].poses, out[False].poses)


def test_live_bank_holds_a_bounded_number_of_rows_however_long_the_run():
    src, events = _events()
    config = Config()
    config.live.latency_samples = 500
    bank = EstimatorBank(["rosam", "ekf"], config, Problems(), out=open(os.devnull, "w"))
    bank.start(list(src.meta.known_anchors))
    n_odometry = sum(1 for ev in events if type(ev).__name__ == "OdometryEvent")
    for batch in by_stamp(events):
        bank.feed(batch)
    sm, ekf = bank.estimators["rosam"], bank.estimators["ekf"]
    assert n_odometry > 2 * SMALL_CHUNK  # the run is longer than what stays in memory
    assert sm.track._ev.in_memory <= SMALL_CHUNK
    assert ekf._track._rows.in_memory <= SMALL_CHUNK
    for ring in bank.latencies.values():
        assert ring._a.size == 500 and len(ring) == 500
    written = bank.finish(None, io.StringIO().write)
    assert written == {}
    assert len(sm.final_trajectory().t) >= n_odometry  # every odometry time, read back from disk
    assert len(ekf.final_trajectory().t) >= n_odometry - 1
