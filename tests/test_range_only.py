"""Range noise from the data and range-only tracking (issue 10).

The smoother's range noise estimate (rosam/smoother/range_noise.py) lands near the
simulator's true noise, is not inflated by NLOS outliers and never NaN; without odometry the
smoother follows a walking tag without lag on the DWM1001 stand-in (sim:dwm1001), its rounds
stamped one line at a time as a device reports them."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rosam.config import load_config, merge
from rosam.core.events import RangeEvent
from rosam.core.range_noise import AdaptiveRangeSigma
from rosam.metrics import Rigid2D, ate, position_errors
from rosam.pipeline import run_pipeline
from rosam.smoother.config import OdometryConfig, WindowConfig
from rosam.smoother.track import Track


def _run(spec: str, **range_settings):
    config = load_config(None)
    if range_settings:
        config = merge(config, {"rosam": {"range": range_settings}})
    res = run_pipeline(spec, ["rosam"], config, refine=False, progress=False)
    return res, res.result.runs["rosam"]


def test_the_smoother_tracks_the_dwm1001_stand_in_without_lag():
    res, run = _run("sim:dwm1001?seed=0")
    gt = res.source.meta.ground_truth
    traj = run.online.trajectory()
    t, e = position_errors(traj, gt, Rigid2D.identity())  # the known anchors fix the frame
    assert np.median(e) <= 0.10 and np.percentile(e, 90) <= 0.25, (np.median(e), np.percentile(e, 90))
    # No lag: the error along the direction of travel averages out (a 2 s lag was 1.6 m).
    xy = traj.positions_at(t)
    ref = gt.trajectory.positions_at(t)
    v = np.gradient(ref, t, axis=0)
    along = np.sum((xy - ref) * v, axis=1) / np.maximum(np.linalg.norm(v, axis=1), 1e-9)
    assert abs(float(np.mean(along))) <= 0.03


def test_the_range_noise_from_the_data_is_the_rangers_and_is_used_by_default():
    _, run = _run("sim:default?seed=0&duration_s=60")  # 0.08 m noise; the default uses it
    extra = run.estimator.stats.extra
    assert extra["range_sigma_m"] == extra["range_sigma_estimate_m"] == pytest.approx(0.08, rel=0.15)
    _, run = _run("sim:default?seed=0&duration_s=60", sigma_from_data="report")
    extra = run.estimator.stats.extra
    assert extra["range_sigma_estimate_m"] == pytest.approx(0.08, rel=0.15)
    assert extra["range_sigma_m"] == 0.5  # reported only
    _, run = _run("sim:default?seed=0&duration_s=60", sigma_from_data="off")
    assert "range_sigma_estimate_m" not in run.estimator.stats.extra


def test_passing_over_the_only_anchor_does_not_fold_the_track():
    """Ranges weighed at their true 0.08 m, the path crossing its one anchor: without the
    second-order term of a short range the linearised factor folds the track round the anchor
    there (seeds 0-3 online ATE 0.20 / 0.15 / 0.21 / 0.13 m with it, 0.23 / 0.12 / 0.36 / 0.17
    m without; dead reckoning 0.47 m on seed 1). Over seeds, since which seed folds moves with
    the start-up's solve."""
    figures: dict = {True: [], False: []}
    for seed in range(4):
        for near_field in (True, False):
            res, run = _run(f"sim:oneanchor?seed={seed}", near_field=near_field)
            assert run.estimator.stats.extra["range_sigma_m"] < 0.12  # the data's sigma, used
            figures[near_field].append(ate(run.online.trajectory(), res.source.meta.ground_truth)[0])
    on, off = np.array(figures[True]), np.array(figures[False])
    assert np.max(off - on) > 0.1 and np.median(on) < np.median(off), figures
    assert np.all(on < 0.25), figures


def test_nlos_outliers_do_not_inflate_the_estimate():
    # 20 % of the ranges 1-10 m long: the gate rejects most, the MAD ignores the rest (their
    # standard deviation is metres). Used, the estimate tightens the gate on them too.
    spec = "sim:random?seed=1&nlos_rate=0.2&nlos_max=10&duration_s=150"
    _, run = _run(spec)
    assert run.estimator.stats.extra["range_sigma_estimate_m"] == pytest.approx(0.08, rel=0.2)
    # reported only: the gate at the prior 0.5 m lets more of them through
    _, run = _run(spec, sigma_from_data="report")
    assert run.estimator.stats.extra["range_sigma_estimate_m"] < 0.15


def test_the_robust_scale_never_nan_and_keeps_its_floor():
    s = AdaptiveRangeSigma(0.5, 50, 0.03, 5.0)
    for _ in range(100):
        s.add(float("nan"))
        s.add(0.0)  # quantised, repeated ranges: a MAD of 0
    assert s.sigma == 0.03 and s.samples == 100
    rng = np.random.default_rng(0)
    s = AdaptiveRangeSigma(0.5, 400, 0.03, 5.0)
    for y in rng.normal(0.0, 0.1, 400):
        s.add(float(y) + (3.0 if rng.random() < 0.1 else 0.0))  # 10 % outliers
    assert math.isfinite(s.sigma) and s.sigma == pytest.approx(0.1, rel=0.2)


def test_a_round_stamped_with_its_keyframe_joins_it_at_once():
    tr = Track(WindowConfig(), OdometryConfig(), 0.1, np.zeros(3), np.eye(3) * 1e-4)
    placed = []
    for k in range(40):  # 10 Hz lines of 4 ranges, one stamp each, 2 ms of jitter
        t = 0.1 * k + (0.002 if k % 2 else -0.002)
        for a in "abcd":
            placed += [r for r in tr.take(RangeEvent(t, a, 5.0)) if hasattr(r, "anchor")]
    late = [r for r in placed if r.t > 2.5]  # once range-only (after 2 s): on the round's own keyframe
    assert late and all(tr.kf_t[r.k] == r.t for r in late)
