"""A stated range sigma is a prior, not the truth (issue 22): both estimators find the factor
between the ranges' real noise and their statement from the data, report it, and weigh the
ranges by it; a solver error is never silent; the held-out kinds of data have simulators."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rosam.config import load_config
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.pipeline import run_pipeline
from rosam.sources import open_source

CONFIG = load_config(None)


def _stats(spec: str, names=("rosam", "ekf")) -> dict:
    res = run_pipeline(spec, list(names), CONFIG, refine=False, progress=False)
    return {n: res.metrics["estimators"][n] for n in names}


@pytest.mark.parametrize("true_sigma, stated", [(0.4, 0.08), (0.05, 0.4)])
def test_both_estimators_find_how_wrong_a_statement_is(true_sigma, stated):
    """Ranges stating 5x less (or 8x more) than their real noise: both estimators' factor is
    the data's within 25 %."""
    spec = f"sim:default?duration_s=60&range_sigma={true_sigma}&stated_sigma={stated}&known_anchors=true"
    m = _stats(spec)
    want = true_sigma / stated
    assert m["rosam"]["stats"]["stated_sigma_factor"] == pytest.approx(want, rel=0.25)
    assert m["ekf"]["stats"]["stated_sigma_factor"] == pytest.approx(want, rel=0.25)


def test_an_optimistic_statement_no_longer_refuses_every_range():
    """Heavy-tailed acoustic-like ranges stating a sigma 5x too small: before, every fit was
    refused for contradicting the statement and both estimators fell back to dead reckoning;
    now the anchors enter with the data's spread and the track beats dead reckoning."""
    spec = "sim:acoustic"
    res = run_pipeline(spec, ["rosam", "ekf", "deadreckoning"], CONFIG, refine=False, progress=False)
    e = res.metrics["estimators"]
    dr = e["deadreckoning"]["ate_online_m"]
    for name in ("rosam", "ekf"):
        assert e[name]["stats"]["anchors_initialised" if name == "rosam" else "anchors_in_state"] >= 3
        assert e[name]["ate_online_m"] < dr, (name, e[name]["ate_online_m"], dr)


def test_a_solver_error_is_a_warning_with_its_count(monkeypatch):
    """A solver error the smoother survives (it rebuilds from the last good estimate) is in
    metrics.json's warnings with its count and message, and so on the console and in report.md."""
    from rosam.report.markdown import report_markdown
    from rosam.smoother import window

    real = window.Window.solver_update
    calls = {"n": 0}

    def failing(self, graph, values, stamps):
        calls["n"] += 1
        if calls["n"] in (10, 25):  # of the 37 updates of this run
            raise RuntimeError("Indeterminant linear system detected while working near variable 7")
        return real(self, graph, values, stamps)

    monkeypatch.setattr(window.Window, "solver_update", failing)
    res = run_pipeline("sim:default?duration_s=30", ["rosam"], CONFIG, refine=False, progress=False)
    m = res.metrics["estimators"]["rosam"]
    assert m["solver_errors"] >= 2
    lines = [w for w in res.metrics["warnings"] if "solver error" in w]
    assert lines and lines[0].startswith(f"rosam: {m['solver_errors']} solver error(s)")
    assert "Indeterminant linear system" in lines[0]
    md = report_markdown(res.metrics, res.source.meta, res.config, None, {}, image=None)
    assert "## Warnings" in md and "solver error" in md


def test_sim_states_what_it_is_told_and_odometry_covariance_is_honest():
    """stated_sigma goes on every range; odom_states_cov puts the covariance each increment was
    drawn with on it (positive definite, and the increments' errors match it); start_pose_known
    off leaves the start pose out; range_tail_dof gives heavy tails."""
    src = open_source("sim:default?duration_s=200&stated_sigma=0.3&odom_states_cov=true&start_pose_known=false"
                      "&range_tail_dof=2", CONFIG)
    assert src.meta.start_pose is None
    events = list(src)
    ranges = [e for e in events if isinstance(e, RangeEvent)]
    odo = [e for e in events if isinstance(e, OdometryEvent)]
    assert ranges and all(r.sigma == 0.3 for r in ranges)
    for e in odo[1:50]:
        c = e.cov_matrix()
        assert np.all(np.linalg.eigvalsh(c) > 0) and np.allclose(c, c.T)
    gt = src.meta.ground_truth
    err = np.array([r.range for r in ranges]) - np.hypot(
        *(gt.trajectory.positions_at(np.array([r.t for r in ranges]))
          - np.array([gt.anchors[r.anchor] for r in ranges])).T)
    mad = 1.4826 * np.median(np.abs(err - np.median(err)))
    assert np.mean(np.abs(err) > 6 * mad) > 0.005  # Gaussian noise has none this far out

    # the distance error of each increment, normalised by its stated sigma, is a unit normal
    plain = open_source("sim:default?duration_s=200&odom_states_cov=true", CONFIG)
    truth = plain.meta.ground_truth.trajectory
    z = []
    prev = None
    for e in plain:
        if isinstance(e, OdometryEvent):
            if prev is not None:
                p0, p1 = truth.poses_at(np.array([prev, e.t]))
                d = math.hypot(*(p1[:2] - p0[:2]))
                c = e.cov_matrix()
                z.append((e.distance - d) / math.sqrt(c[0, 0] + c[1, 1]))
            prev = e.t
    assert 0.8 < np.std(z) < 1.2
