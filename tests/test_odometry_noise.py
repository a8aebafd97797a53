"""The odometry's noise is a prior too (issue 22, items 3 and 8): the EKF learns a variance
factor on its odometry model from the ranges' innovations, weighted by the odometry's share of
each, and no longer lets ranges pull the track off odometry that is better than its model."""
from __future__ import annotations

import math

import pytest

from rosam.config import load_config
from rosam.core.noise_scale import CHI2_1_MEDIAN, NoiseScale
from rosam.pipeline import run_pipeline


def _scale(**kw) -> NoiseScale:
    return NoiseScale(**{"lo": 1e-3, "hi": 1.0, "prior_weight": 3.0, "window": 200, **kw})


def test_small_innovations_where_odometry_dominates_lower_the_factor():
    s = _scale()
    for _ in range(200):
        s.add(0.01, 1.0)
    assert s.factor < 0.05
    assert s.factor >= 1e-3  # bounded


def test_ranges_with_no_odometry_share_teach_nothing():
    s = _scale()
    for _ in range(1000):
        s.add(0.01, 0.0)
        s.add(float("nan"), 1.0)
        s.add(0.01, float("inf"))
    assert s.factor == 1.0 and s.samples == 0


def test_an_honest_model_stays_and_multipath_moves_it_a_bounded_step():
    s = NoiseScale(lo=1e-3, hi=1e3, prior_weight=3.0, window=200)
    # honest NIS: half above the median, half below: the factor stays near 1
    for k in range(400):
        s.add(CHI2_1_MEDIAN * (3.0 if k % 2 else 0.3), 0.8)
    assert 0.5 < s.factor < 2.0
    before = s.log_f
    s.add(1e6, 0.8)  # one multipath range: one step, however large
    assert abs(s.log_f - before) < 0.05


def test_a_dense_ranger_leaves_the_factor_to_ranges_after_odometry_stretches():
    dense, sparse = _scale(), _scale()
    for _ in range(100):
        dense.add(0.01, 0.05)
        sparse.add(0.01, 0.9)
    assert dense.factor > sparse.factor


def test_the_ekf_trusts_odometry_better_than_its_model():
    """sim:known's wheel odometry is ~3x better (in sigma) than the EKF's default model: the
    learnt factor is well below 1 and the track better than with the model taken as it is."""
    spec = "sim:known?duration_s=60"
    cfg = load_config(None)
    off = load_config(None)
    off.ekf.noise.odometry_factor_adaptive = False
    on = run_pipeline(spec, ["ekf"], cfg, refine=False, progress=False).metrics["estimators"]["ekf"]
    fixed = run_pipeline(spec, ["ekf"], off, refine=False, progress=False).metrics["estimators"]["ekf"]
    assert on["stats"]["odometry_noise_factor"] < 0.5
    assert "odometry_noise_factor" not in fixed["stats"]
    assert on["ate_online_m"] < fixed["ate_online_m"] - 0.01
    assert math.isfinite(on["ate_online_m"])


@pytest.mark.parametrize("spec", ["sim:noodom?duration_s=30"])
def test_without_odometry_there_is_no_factor(spec):
    m = run_pipeline(spec, ["ekf"], load_config(None), refine=False, progress=False).metrics["estimators"]["ekf"]
    assert "odometry_noise_factor" not in m["stats"]
