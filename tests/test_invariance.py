"""Properties every estimator must have, whatever its tuning:

- the map's frame is the start pose's: rotating and translating the start pose (and with it
  the ground truth and any known anchors) leaves every aligned metric unchanged;
- ground truth never reaches an estimator: stripping it from a source gives bit-identical
  estimates.
"""
from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest

from rosam.config import load_config
from rosam.core import se2
from rosam.core.source import GroundTruth, KnownAnchor, Source
from rosam.core.trajectory import Trajectory
from rosam.pipeline import run_pipeline
from rosam.estimators import ESTIMATORS
from rosam.sources import open_source

ALIGNED = ["ate_online_m", "ate_final_m", "ate_refined_m", "anchor_rmse_m", "endpoint_error_m",
           "range_residual_mean_m"]
# Round-off only: the EKF and dead reckoning move by < 1e-9 m. The smoother is translation
# invariant to 1e-7 m, but iSAM2 decides relinearisation per coordinate of each variable's
# delta, and a Point2 anchor's delta is in the world frame: a rotated frame relinearises at
# other updates (range-only, 10 keyframes a second: 6 mm of a 0.14 m online ATE).
TOLERANCE_M = {"ekf": 1e-6, "deadreckoning": 1e-6, "rosam": 1e-2}
SPEC = "sim:default?seed=4&duration_s=90"


def moved(src: Source, T) -> Source:
    """The same events seen from a start pose moved by the SE(2) transform ``T``: odometry is
    in the body frame and ranges are distances, so only the metadata changes."""
    T = np.asarray(T, dtype=float)
    m = src.meta

    def xy(p):
        return tuple(float(v) for v in se2.compose(T, (p[0], p[1], 0.0))[:2])

    gt = None
    if m.ground_truth is not None:
        tr = m.ground_truth.trajectory
        poses = se2.compose_many(np.tile(T, (len(tr), 1)), tr.poses)
        gt = GroundTruth(Trajectory(tr.t.copy(), poses), {k: xy(v) for k, v in m.ground_truth.anchors.items()},
                         m.ground_truth.valid_from)
    start = tuple(float(v) for v in se2.compose(T, m.start_pose)) if m.start_pose is not None else None
    known = [KnownAnchor(a.id, *xy((a.x, a.y)), a.sigma) for a in m.known_anchors]
    return Source(dataclasses.replace(m, start_pose=start, known_anchors=known, ground_truth=gt), list(src))


def _names(wanted):
    """The estimators that import (the smoother needs gtsam), through the registry."""
    out = []
    for name in wanted:
        try:
            importlib.import_module(ESTIMATORS[name][0])
        except ImportError:
            continue
        out.append(name)
    return out


def _metrics(src: Source, names) -> dict:
    return run_pipeline(src, names, load_config(), refine=True, progress=False).metrics["estimators"]


@pytest.mark.parametrize("spec", [SPEC, "sim:noodom?seed=1&duration_s=60"])
def test_moving_the_start_pose_leaves_every_aligned_metric_unchanged(spec):
    names = _names(["ekf", "deadreckoning", "rosam"])
    cfg = load_config()
    base = _metrics(open_source(spec, cfg), names)
    for T in [(0.0, 0.0, 1.3), (250.0, -75.0, -2.6)]:
        other = _metrics(moved(open_source(spec, cfg), T), names)
        for name in names:
            for key in ALIGNED:
                a, b = base[name][key], other[name][key]
                if a is None or b is None:
                    assert a is None and b is None, (name, key, T)
                    continue
                assert abs(a - b) <= TOLERANCE_M[name], (name, key, T, a, b)


def test_stripping_ground_truth_gives_bit_identical_estimates():
    names = _names(["ekf", "deadreckoning", "rosam"])
    cfg = load_config()
    src = open_source(SPEC, cfg)
    events = list(src)
    runs = []
    for meta in (src.meta, dataclasses.replace(src.meta, ground_truth=None)):
        res = run_pipeline(Source(meta, events), names, cfg, refine=True, progress=False).result
        runs.append(res.runs)
    for name in names:
        a, b = runs[0][name], runs[1][name]
        assert np.array_equal(a.online.trajectory().poses, b.online.trajectory().poses), name
        assert np.array_equal(a.final.poses, b.final.poses), name
        ea, eb = a.final_estimate, b.final_estimate
        assert np.array_equal(ea.pose, eb.pose), name
        assert sorted(ea.anchors) == sorted(eb.anchors)
        for k in ea.anchors:
            assert np.array_equal(ea.anchors[k].xy, eb.anchors[k].xy), (name, k)


@pytest.mark.slow
def test_the_ekf_on_plaza2_does_not_depend_on_the_start_heading():
    # Its aligned ATE moved from 0.57 to 0.77 m with the start heading while the survey's
    # multilateration searched an axis-aligned grid.
    cfg = load_config()
    base = _metrics(open_source("plaza2", cfg), ["ekf"])["ekf"]
    other = _metrics(moved(open_source("plaza2", cfg), (-30.0, 12.0, 3.0)), ["ekf"])["ekf"]
    for key in ALIGNED:
        if base[key] is None:
            assert other[key] is None, key
            continue
        assert abs(base[key] - other[key]) <= TOLERANCE_M["ekf"], (key, base[key], other[key])


@pytest.mark.parametrize("spec", ["sim:nlos?seed=0&duration_s=120", "sim:rangeonly?seed=1&duration_s=40"])
def test_how_often_estimates_are_read_does_not_change_them(spec):
    """Estimates are built when asked (the smoother's newest marginal; live reads them at
    display rate), so a caller reading one after every event and one reading every 7th get
    the same estimates at the events both read, and the same final trajectory."""
    from rosam.core.source import EstimatorContext
    from rosam.estimators import make_estimator

    cfg = load_config()
    src = open_source(spec, cfg)
    events = list(src)
    for name in _names(["ekf", "rosam"]):
        out = []
        for every in (1, 7):
            est = make_estimator(name, cfg, EstimatorContext.from_meta(src.meta, use_known_anchors=False))
            seen = []
            for n, ev in enumerate(events):
                est.process(ev)
                if n % every == 0:
                    e = est.estimate()
                    if n % 7 == 0 and e is not None:
                        seen.append((n, e))
            est.finish()
            out.append((est.final_trajectory().poses, seen))
        (pa, sa), (pb, sb) = out
        assert np.array_equal(pa, pb), name
        assert [n for n, _ in sa] == [n for n, _ in sb], name
        for (n, ea), (_, eb) in zip(sa, sb):
            assert np.array_equal(ea.pose, eb.pose), (name, n)
            assert np.array_equal(ea.cov, eb.cov), (name, n)
            for k in ea.anchors:
                assert np.array_equal(ea.anchors[k].xy, eb.anchors[k].xy), (name, n, k)
