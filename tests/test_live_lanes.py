"""`rosam live` runs each estimator on a thread of its own (issue 26, "never a blocked reader"):
an estimator stuck in a long call holds up neither the loop that hands out batches nor the
other estimator, sees every event in order, and is waited for at a stop. Every wait here is on
the thing itself (an estimator entered its call, a lane is idle), with bounds a far slower
machine would not reach; no assertion depends on how fast anything ran."""
from __future__ import annotations

import io
import json
import threading

import numpy as np
import pytest

import rosam.live.bank as bank_module
from rosam.core.estimator import Estimate, EstimatorStats
from rosam.core.events import OdometryEvent
from rosam.core.source import Problems
from rosam.core.trajectory import Trajectory
from rosam.live.bank import Inbox, LaneBank
from rosam.live.loop import Batch

BOUND_S = 60.0  # "never" on any machine this runs on


class FakeEstimator:
    """Records what it processed; ``gate`` (an Event) makes process() wait until it is set."""

    def __init__(self, name: str, gate: threading.Event | None = None, fail_at: int | None = None):
        self.name, self.gate, self.fail_at = name, gate, fail_at
        self.stats = EstimatorStats()
        self.seen: list[float] = []
        self.entered = threading.Event()

    def process(self, ev) -> None:
        self.entered.set()
        if self.gate is not None:
            assert self.gate.wait(BOUND_S), "the test never released the gate"
        if self.fail_at is not None and len(self.seen) == self.fail_at:
            raise RuntimeError("broken on purpose")
        self.seen.append(ev.t)

    def estimate(self):
        if not self.seen:
            return None
        return Estimate(t=self.seen[-1], pose=np.array([self.seen[-1], 0.0, 0.0]), cov=np.eye(3))

    def finish(self) -> None:
        pass

    def final_trajectory(self) -> Trajectory:
        return Trajectory(np.array(self.seen), np.zeros((len(self.seen), 3)))


def _bank(monkeypatch, fakes: dict, **kw) -> tuple[LaneBank, io.StringIO]:
    monkeypatch.setattr(bank_module, "make_estimator", lambda name, config, ctx, robots=None: fakes[name])
    out = io.StringIO()
    bank = LaneBank(list(fakes), None, Problems(), out=out, **kw)
    bank.start([])
    return bank, out


def _batch(k: int) -> Batch:
    t = 1.0 + 0.1 * k
    return Batch(t, [OdometryEvent.unicycle(t, 0.01, 0.0)])


def _lines(out: io.StringIO, name: str) -> list[float]:
    return [p["t"] for p in map(json.loads, out.getvalue().splitlines()) if p["estimator"] == name]


def _feed_all(bank, batches) -> None:
    """Feed from another thread, bounded: a feed that waited on a blocked estimator fails."""
    th = threading.Thread(target=lambda: [bank.feed(b) for b in batches])
    th.start()
    th.join(BOUND_S)
    assert not th.is_alive(), "feeding waited on an estimator"


def test_a_stuck_estimator_holds_up_neither_the_feed_nor_the_other_estimator(monkeypatch):
    gate = threading.Event()
    slow, fast = FakeEstimator("rosam", gate), FakeEstimator("ekf")
    bank, out = _bank(monkeypatch, {"rosam": slow, "ekf": fast})
    batches = [_batch(k) for k in range(50)]
    _feed_all(bank, batches)
    assert bank.inboxes["ekf"].wait_idle(BOUND_S)
    assert slow.entered.wait(BOUND_S) and not gate.is_set()  # rosam: still inside its first call
    assert _lines(out, "ekf") == [b.t for b in batches] and _lines(out, "rosam") == []
    gate.set()
    assert bank.wait_idle(BOUND_S)
    assert _lines(out, "rosam") == [b.t for b in batches]  # every batch, in order, once free
    assert slow.seen == fast.seen == [b.t for b in batches]
    bank.settle(BOUND_S, lambda m: None)
    assert all(not th.is_alive() for th in bank.threads.values())


def test_a_full_inbox_never_waits_its_writer_and_keeps_every_event_in_order():
    box = Inbox(limit=3)
    for k in range(10):
        box.put([k], float(k))  # no reader at all: a put that waited would hang here
    assert len(box) == 3 and box.joined == 7
    items = [box.get() for _ in range(3)]
    assert items == [([0], 0.0), ([1], 1.0), ([2, 3, 4, 5, 6, 7, 8, 9], 2.0)]  # the oldest stamp kept


def test_an_estimator_far_behind_prints_fewer_poses_but_estimates_every_event(monkeypatch):
    gate = threading.Event()
    slow = FakeEstimator("rosam", gate)
    bank, out = _bank(monkeypatch, {"rosam": slow}, inbox_batches=5)
    bank.feed(_batch(0))
    assert slow.entered.wait(BOUND_S)  # the lane holds batch 0, inside process()
    batches = [_batch(k) for k in range(1, 21)]
    _feed_all(bank, batches)
    gate.set()
    assert bank.wait_idle(BOUND_S)
    assert slow.seen == [_batch(k).t for k in range(21)]
    assert len(_lines(out, "rosam")) == 1 + 5  # batch 0, then one pose per inbox slot
    said = []
    bank.settle(BOUND_S, said.append)
    assert any("the poses of 15 batch(es) were not printed" in m for m in said), said


def test_a_stop_waits_for_the_call_under_way_and_drops_what_is_left_beyond_the_budget(monkeypatch):
    gate = threading.Event()
    slow, fast = FakeEstimator("rosam", gate), FakeEstimator("ekf")
    bank, out = _bank(monkeypatch, {"rosam": slow, "ekf": fast})
    _feed_all(bank, [_batch(k) for k in range(10)])
    assert slow.entered.wait(BOUND_S)
    said = []
    settled = threading.Thread(target=bank.settle, args=(0.0, said.append))
    settled.start()
    assert bank.inboxes["ekf"].wait_idle(BOUND_S)
    # the budget is spent at once: what rosam has not taken is dropped, its call finishes
    box = bank.inboxes["rosam"]
    assert box._cv.acquire(timeout=BOUND_S)
    try:
        assert box._cv.wait_for(lambda: not box._items, BOUND_S)
    finally:
        box._cv.release()
    gate.set()
    settled.join(BOUND_S)
    assert not settled.is_alive()
    assert slow.seen == [_batch(0).t] and len(fast.seen) == 10
    assert any(m.startswith("rosam: stopped with 9 received batch(es) not estimated") for m in said), said
    assert _lines(out, "rosam") == [_batch(0).t]


def test_an_estimator_that_raises_stops_alone_and_is_reported(monkeypatch):
    bad, good = FakeEstimator("rosam", fail_at=3), FakeEstimator("ekf")
    bank, out = _bank(monkeypatch, {"rosam": bad, "ekf": good})
    _feed_all(bank, [_batch(k) for k in range(8)])
    assert bank.wait_idle(BOUND_S)
    said = []
    bank.settle(BOUND_S, said.append)
    assert len(_lines(out, "ekf")) == 8 and len(_lines(out, "rosam")) == 3
    assert any("rosam: failed and stopped: RuntimeError: broken on purpose" in m for m in said), said
    assert bank.failures == ["rosam (RuntimeError: broken on purpose)"]


@pytest.mark.parametrize("n", [1, 2])
def test_lanes_and_the_bank_on_the_callers_thread_print_the_same_lines_per_estimator(monkeypatch, n):
    from rosam.live.bank import EstimatorBank

    names = ["rosam", "ekf"][:n]
    batches = [_batch(k) for k in range(30)]
    lanes, out = _bank(monkeypatch, {m: FakeEstimator(m) for m in names})
    _feed_all(lanes, batches)
    assert lanes.wait_idle(BOUND_S)
    fakes = {m: FakeEstimator(m) for m in names}
    monkeypatch.setattr(bank_module, "make_estimator", lambda name, config, ctx, robots=None: fakes[name])
    plain_out = io.StringIO()
    plain = EstimatorBank(names, None, Problems(), out=plain_out)
    plain.start([])
    for b in batches:
        plain.feed(b)
    for m in names:
        assert _lines(out, m) == _lines(plain_out, m)
