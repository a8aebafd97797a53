"""The EKF's estimate is a copy of its state taken in a bounded number of reads, whatever the
number of anchors (issue 26: with 64 anchors one estimate() cost about half a range update),
and it is exactly what a fresh read of the state gives, after every kind of event."""
from __future__ import annotations

import numpy as np
import pytest

from ekf_baseline.ekf import EKF
from rosam.config import load_config
from rosam.core.source import EstimatorContext
from rosam.sources import open_source

CONFIG = load_config(None)


def _reference(ekf: EKF) -> dict:
    """The estimate read afresh from the filter's state, one anchor at a time."""
    x, P = ekf.kf.x, ekf.kf.P
    return {"t": ekf._t, "pose": x[:3], "cov": P[:3, :3],
            "anchors": {a: (x[i:i + 2], P[i:i + 2, i:i + 2]) for a, i in ekf.anchors.index.items()},
            "calibration": ekf.calibration.estimate().as_dict(), "pending": dict(ekf.anchors.pending)}


def _same(est, ref: dict) -> None:
    assert est.t == ref["t"]
    assert np.array_equal(est.pose, ref["pose"]) and np.array_equal(est.cov, ref["cov"])
    assert sorted(est.anchors) == sorted(ref["anchors"]) and len(est.anchors) == len(ref["anchors"])
    for a, (xy, cov) in ref["anchors"].items():
        assert a in est.anchors
        assert np.array_equal(est.anchors[a].xy, xy) and np.array_equal(est.anchors[a].cov, cov)
    assert dict(est.anchors.items()).keys() == ref["anchors"].keys()
    assert est.calibration.as_dict() == ref["calibration"] and est.pending == ref["pending"]


def _kind(ev, before: dict, after: dict) -> str:
    """What the event did, from the stats that moved."""
    moved = sorted(k for k in after if after[k] != before.get(k))
    return f"{type(ev).__name__}:{','.join(moved) or 'state'}"


@pytest.mark.parametrize("spec", [
    # unknown anchors: surveyed in, NLOS ranges gated and blocks reset, a per-anchor calibration
    "sim:nlos?duration_s=40&seed=1",
    # known anchors, no start pose: the start hold (no estimate), then the filter
    "sim:known?duration_s=20&start_pose_known=false",
    # a stated start that contradicts the anchors: the filter restarts from theirs
    "sim:known?duration_s=20&start_heading_error=3.14159",
])
def test_estimate_equals_a_fresh_read_after_every_kind_of_event(spec):
    src = open_source(spec, CONFIG)
    ekf = EKF(CONFIG.ekf, EstimatorContext.from_meta(src.meta))
    kinds = set()
    for ev in src:
        before = ekf.stats.as_dict()
        ekf.process(ev)
        est = ekf.estimate()
        kinds.add(_kind(ev, before, ekf.stats.as_dict()))
        if est is None:
            assert ekf.hold is not None or ekf._t is None
            kinds.add("held")
            continue
        _same(est, _reference(ekf))
    # the stream did exercise the lifecycle it was chosen for
    seen = ",".join(sorted(kinds))
    if "nlos" in spec:
        assert "anchors_surveyed" in seen and "ranges_rejected" in seen and "ranges_used" in seen, seen
    elif "start_pose_known" in spec:
        assert "held" in kinds and "start_from_ranges" in seen, seen
    else:
        assert "start_pose_contradicted" in seen, seen


def test_a_caller_mutating_the_estimate_cannot_touch_the_filter():
    src = open_source("sim:nlos?duration_s=20&seed=1", CONFIG)
    ekf = EKF(CONFIG.ekf, EstimatorContext.from_meta(src.meta))
    for ev in src:
        ekf.process(ev)
    assert len(ekf.anchors.index) >= 3
    x, P = ekf.kf.x.copy(), ekf.kf.P.copy()
    ref = _reference(ekf)
    ref = {k: ({a: (xy.copy(), c.copy()) for a, (xy, c) in v.items()} if k == "anchors" else
               v.copy() if isinstance(v, np.ndarray) else v) for k, v in ref.items()}
    est = ekf.estimate()
    est.pose[:] = 1e6
    est.cov[:] = -1.0
    for a in list(est.anchors):
        est.anchors[a].xy[:] = 1e6
        est.anchors[a].cov[:] = -1.0
    est.calibration.scale = 99.0
    est.calibration.per_anchor["x"] = (1.0, 2.0)
    est.pending["x"] = "mine"
    with pytest.raises(TypeError):
        est.anchors["new"] = est.anchors[a]  # read-only, as the filter's own map must be
    assert np.array_equal(ekf.kf.x, x) and np.array_equal(ekf.kf.P, P)
    _same(ekf.estimate(), ref)
    # each estimate owns its copy: an earlier one, mutated, leaves a later one alone
    first, second = ekf.estimate(), ekf.estimate()
    some = next(iter(first.anchors))
    kept = float(second.anchors[some].xy[0])
    first.anchors[some].xy[0] += 1.0
    assert second.anchors[some].xy[0] == kept
    assert first.anchors[some] is first.anchors[some]  # read twice, the same object


class _CountingArray(np.ndarray):
    reads = 0

    def __getitem__(self, key):
        _CountingArray.reads += 1
        return np.asarray(super().__getitem__(key))


def test_estimate_reads_the_covariance_a_bounded_number_of_times_whatever_the_anchors():
    spec = "sim?n_anchors=64&layout=random&field_size=20&duration_s=1&range_rate=1.25&known_anchors=true"
    src = open_source(spec, CONFIG)
    ekf = EKF(CONFIG.ekf, EstimatorContext.from_meta(src.meta))
    for ev in src:
        ekf.process(ev)
    assert len(ekf.anchors.index) == 64
    P = ekf.kf.P
    ekf.kf.P = P.view(_CountingArray)
    _CountingArray.reads = 0
    try:
        est = ekf.estimate()
    finally:
        ekf.kf.P = P
    assert _CountingArray.reads <= 3, "P read once per anchor: a rebuild, not a copy"
    assert len(est.anchors) == 64
