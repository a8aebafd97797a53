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
    sm, ekf = bank.estimators["rosam"].first, bank.estimators["ekf"].first  # one robot: the one copy
    assert n_odometry > 2 * SMALL_CHUNK  # the run is longer than what stays in memory
    assert sm.track._ev.in_memory <= SMALL_CHUNK
    assert ekf._track._rows.in_memory <= SMALL_CHUNK
    for ring in bank.latencies.values():
        assert ring._a.size == 500 and len(ring) == 500
    written = bank.finish(None, io.StringIO().write)
    assert written == {}
    assert len(sm.final_trajectory().t) >= n_odometry  # every odometry time, read back from disk
    assert len(ekf.final_trajectory().t) >= n_odometry - 1


def test_live_scale_rows_keep_one_buffer_however_often_they_are_cut():
    # The scale fit's bounded history (2 x scale_history rows, cut to the newest half) lived in a
    # new array after every cut and grew by doubling past its bound: RSS steps on a live run.
    # On a live source it is now one buffer at its bound from the start, cut in place.
    src, events = _events()
    config = Config()
    config.rosam.range.scale_history = 100
    ctx = EstimatorContext(start_pose=src.meta.start_pose, known_anchors=tuple(src.meta.known_anchors), finite=False)
    est = make_estimator("rosam", config, ctx).first  # one robot: the smoother itself
    rows = est.window.scale._rows
    buffer, cuts, before = rows._a, 0, 0
    for ev in events:
        est.process(ev)
        cuts += len(rows) < before
        before = len(rows)
        assert rows._a is buffer and len(rows) <= 2 * 100 + 1
    assert cuts >= 3  # cut often, never reallocated


def test_rows_keep_last_keeps_the_newest_in_order():
    from rosam.smoother.rows import Rows

    r = Rows(2, 4)
    for i in range(9):
        r.append((i, -i))
    buffer = r._a
    r.keep_last(3)
    np.testing.assert_array_equal(r.array(), [[6, -6], [7, -7], [8, -8]])
    assert r._a is buffer
    r.reserve(64)
    np.testing.assert_array_equal(r.array(), [[6, -6], [7, -7], [8, -8]])
    assert len(r._a) == 64


def _normal_inputs(n_rows: int, seed: int = 5):
    rng = np.random.default_rng(seed)
    J, M = 4, 2
    j, m = rng.integers(0, J, n_rows), rng.integers(0, M, n_rows)
    x = np.concatenate([rng.uniform(-10, 10, 2 * J), [1.05, 0.97], [0.1, -0.2]])
    px, py = rng.uniform(-10, 10, n_rows), rng.uniform(-10, 10, n_rows)
    z, sig = rng.uniform(1, 15, n_rows), rng.uniform(0.05, 0.5, n_rows)
    cols = np.column_stack([2 * j, 2 * j + 1, 2 * J + m, 2 * J + M + m])
    return x, cols, j, m, J, M, px, py, z, sig, rng.random(n_rows) > 0.1


def test_scale_normal_equations_are_summed_in_bounded_memory_to_the_same_bits():
    import tracemalloc

    from rosam.smoother.config import SmootherConfig
    from rosam.smoother.alternation import robust_weights
    from rosam.smoother.scale import ScaleFit

    fit = ScaleFit(SmootherConfig(), None, None)
    args = _normal_inputs(40_000)  # scale_history's bound: 2 x 20,000 rows
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        H, g = fit._normal(*args)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak < 6e6, f"{peak / 1e6:.1f} MB of temporaries for 40k rows (25 MB when summed at once)"
    # the one-bincount sums it replaced, to the last bit
    x, cols, j, m, J, M, px, py, z, sig, use = args
    n = 2 * J + 2 * M
    ex, ey = x[2 * j] - px, x[2 * j + 1] - py
    s, b = x[2 * J + m], x[2 * J + M + m]
    d = np.maximum(np.hypot(ex, ey), 1e-9)
    res = (s * d + b - z) / sig
    r = fit.cfg.range
    w = robust_weights(res, r.robust_kernel, r.robust_k) * use
    V = np.column_stack([s * ex / d, s * ey / d, d, np.ones_like(d)]) / sig[:, None]
    idx = (cols[:, :, None] * n + cols[:, None, :]).ravel()
    H0 = np.bincount(idx, (w[:, None, None] * V[:, :, None] * V[:, None, :]).ravel(), minlength=n * n).reshape(n, n)
    g0 = np.bincount(cols.ravel(), (w[:, None] * V * res[:, None]).ravel(), minlength=n)
    assert np.array_equal(H, H0) and np.array_equal(g, g0)


HEAP_PROBE = """
import ctypes, sys
import numpy as np
from rosam.live.heap import return_freed_memory
class Mallinfo2(ctypes.Structure):
    _fields_ = [(k, ctypes.c_size_t) for k in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Mallinfo2
if sys.argv[1] == "fixed":
    assert return_freed_memory()
before = libc.mallinfo2().arena
for _ in range(3):  # a fit's temporaries, allocated and freed again and again
    a = np.ones(1_000_000)  # 8 MB
    del a
print(libc.mallinfo2().arena - before)  # what the heap kept of them
"""


def test_live_gives_freed_temporaries_back(tmp_path):
    # glibc raises its mmap threshold to a freed block's size, so the next 8 MB blocks come from
    # its heap, which keeps them (counted by mallinfo2, not by timing or RSS); rosam live fixes
    # the thresholds (rosam.live.heap) and the heap stays small.
    import subprocess
    import sys

    try:
        import ctypes
        ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        pytest.skip("no glibc with mallinfo2 (>= 2.33): the thresholds are glibc's")
    heap = {}
    for mode in ("dynamic", "fixed"):
        p = subprocess.run([sys.executable, "-c", HEAP_PROBE, mode], capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        heap[mode] = int(p.stdout.split()[-1])
    if heap["dynamic"] < 8e6:
        pytest.skip(f"this glibc keeps no freed 8 MB block in its heap ({heap})")
    assert heap["fixed"] < 1e6, heap
