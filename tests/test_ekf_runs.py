"""The EKF on whole runs through the shared runner and metrics: the seed's three indicators
on the default sim, and the Plaza logs with no anchor knowledge (no ground truth reaches the
filter: it is built from the source's EstimatorContext)."""
from __future__ import annotations

import pytest

from ekf_baseline.ekf import EKF
from rosam.config import load_config
from rosam.core.source import EstimatorContext
from rosam.metrics import run_metrics
from rosam.runner import run_estimators
from rosam.sources import open_source


def _metrics(spec: str, use_known_anchors: bool = False) -> dict:
    cfg = load_config()
    src = open_source(spec, cfg)
    ekf = EKF(cfg.ekf, EstimatorContext.from_meta(src.meta, use_known_anchors=use_known_anchors))
    return run_metrics(run_estimators(src, {"ekf": ekf}))["estimators"]["ekf"]


def test_default_sim_meets_the_seed_indicators():
    m = _metrics("sim")
    assert abs(m["range_residual_mean_m"]) < 0.10  # indicator 1: mean range residual
    assert len(m["anchor_error_m"]) == 4 and max(m["anchor_error_m"].values()) < 0.30  # indicator 2
    assert m["endpoint_error_m"] < 0.5  # indicator 3: back at the start after whole laps
    assert m["events_dropped"] == 0 and m["stats"]["anchors_surveyed"] == 4


@pytest.mark.slow
@pytest.mark.parametrize("log", ["plaza1", "plaza2"])
def test_plaza_online_ate_without_anchor_knowledge(log):
    m = _metrics(log)
    assert m["ate_online_m"] <= 1.0
    assert len(m["anchors"]) == 4
    assert 1.0 < m["calibration"]["scale"] < 1.15  # the ranges are long: learnt, not given
