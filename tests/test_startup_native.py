"""The start-up batch solved without a Python factor per range (issue 26's start-up row):
native range factors alternated with the calibration, the scale stepped along its profile,
the exact joint model finishing only where the alternation did not converge."""
from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from rosam.config import Config
from rosam.core.source import EstimatorContext
from rosam.metrics import run_metrics
from rosam.runner import run_estimators
from rosam.smoother.config import SmootherConfig
from rosam.smoother.graph import NATIVE_COST, B, C, WorkBudget, adopt
from rosam.smoother.alternation import ProfileSecant, RangeArrays, distances, profile_gradient, robust_weights
from rosam.smoother.smoother import Smoother
from rosam.sources import open_source


def _arrays(rng, n=200):
    poses = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-3, 3, n)])
    anchors = rng.uniform(-15, 15, (3, 2))
    R = RangeArrays(k=np.arange(n), offset=rng.normal(0, 0.2, (n, 2)), z=np.zeros(n),
                    sigma=rng.uniform(0.05, 0.2, n), pose_key=np.arange(n), anchor_key=np.arange(n),
                    anchor=rng.integers(0, 3, n), calib=np.zeros(n, dtype=np.int64))
    d = distances(R, poses, anchors)
    R.z = 1.03 * d + 0.2 + rng.normal(0, 1, n) * R.sigma * 3  # some past the kernel's corner
    return R, d


def _joint(s, beta, d, R, kernel, k, mean, cov):
    """The calibrated cost at scale s and b = s beta, the geometry held (gtsam's Huber rho)."""
    r = (s * d + s * beta - R.z) / R.sigma
    a = np.abs(r)
    rho = np.where(a <= k, 0.5 * r * r, k * a - 0.5 * k * k) if kernel == "huber" else 0.5 * r * r
    c = np.array([s, s * beta]) - mean
    return float(np.sum(rho) + 0.5 * c @ np.linalg.solve(cov, c))


@pytest.mark.parametrize("kernel", ["huber", "none"])
def test_profile_gradient_is_the_joint_costs_slope_in_the_scale_at_held_geometry(kernel):
    rng = np.random.default_rng(3)
    R, d = _arrays(rng)
    mean, cov = np.array([1.0, 0.0]), np.diag([0.04, 1.0])
    calib = np.array([[1.01, 0.15]])
    g = profile_gradient(d, R, calib, kernel, 1.345, mean, cov)[0]
    beta, h = calib[0, 1] / calib[0, 0], 1e-6
    num = (_joint(1.01 + h, beta, d, R, kernel, 1.345, mean, cov)
           - _joint(1.01 - h, beta, d, R, kernel, 1.345, mean, cov)) / (2 * h)
    assert g == pytest.approx(num, rel=1e-5)
    assert np.all(robust_weights(np.array([0.1, 10.0]), kernel, 1.345) > 0)


def test_profile_secant_steps_to_a_quadratics_floor_and_refuses_a_concave_one():
    sec = ProfileSecant(reach=0.2)
    f_slope = lambda s: 40.0 * (s - 0.95)  # a profile curving up, floor at 0.95
    assert sec.step(np.array([1.0]), np.array([f_slope(1.0)]), np.array([0.999])) is None  # one slope: no secant
    out = sec.step(np.array([0.999]), np.array([f_slope(0.999)]), np.array([0.998]))
    assert out == pytest.approx([0.95])
    sec = ProfileSecant(reach=0.2)
    sec.step(np.array([1.0]), np.array([-1.0]), np.array([1.0]))
    assert sec.step(np.array([0.99]), np.array([1.0]), np.array([0.98])) is None  # curving down
    sec = ProfileSecant(reach=0.01)  # the floor is past one prior sigma: not taken
    sec.step(np.array([1.0]), np.array([f_slope(1.0)]), np.array([0.999]))
    assert sec.step(np.array([0.999]), np.array([f_slope(0.999)]), np.array([0.998])) is None


def test_a_native_budget_counts_its_linearisations_at_their_cost():
    b = WorkBudget(100.0)
    nb = b.native()
    nb.spend(int(50 / NATIVE_COST))
    assert b.left == pytest.approx(50.0) and not nb.spent
    nb.spend(int(60 / NATIVE_COST))
    assert b.spent and nb.spent


def test_adopt_reads_a_batchs_calibration_not_its_bias_variable():
    """An alternation's values hold both its (s, b) and its b / s variables, whose key is the
    window's bias key: the batch's (s, b) is what was solved."""

    class _Track:
        kf_pose = None

    class _Anchors:
        calib = {C(0): np.array([1.0, 0.0])}
        index: dict = {}
        xy: dict = {}

        def changed(self):
            pass

    from rosam.smoother.rows import Rows

    tr = _Track()
    tr.kf_pose = Rows(3)
    tr.kf_pose.append((0.0, 0.0, 0.0))
    v = gtsam.Values()
    v.insert(gtsam.symbol("x", 0), gtsam.Pose2(1.0, 2.0, 0.1))
    v.insert(C(0), np.array([1.05, 0.3]))
    v.insert(B(C(0)), 0.3 / 1.05)
    an = _Anchors()
    assert adopt(v, 0, 1, tr, an)
    assert an.calib[C(0)] == pytest.approx([1.05, 0.3])


def _run(spec, method):
    cfg = SmootherConfig()
    cfg = dataclasses.replace(cfg, refine=dataclasses.replace(cfg.refine, method=method))
    src = open_source(spec, Config())
    sm = Smoother(cfg, EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    m = run_metrics(run_estimators(src, {"rosam": sm}, refine=False))["estimators"]["rosam"]
    return m, sm.stats.extra


def test_the_native_start_up_ends_where_the_joint_model_does():
    """A range scale 7 % off and an offset of 0.5 m, the case where plain block coordinate
    descent crept (anchors 3.5 m off): the start-up's native solve and the joint model's LM
    pick the same basin, with the same costs, and the run gives the same estimate."""
    spec = "sim:loop?seed=1&range_scale=1.07&range_offset=0.5&duration_s=120"
    native, nx = _run(spec, "alternating")
    joint, jx = _run(spec, "custom")
    costs_n = [c for _, c in nx["startup_offset_starts"]]
    costs_j = [c for _, c in jx["startup_offset_starts"]]
    assert costs_n == pytest.approx(costs_j, rel=1e-5)
    assert native["anchor_rmse_m"] < 0.05
    assert native["ate_online_m"] == pytest.approx(joint["ate_online_m"], abs=0.005)
    assert native["ate_final_m"] == pytest.approx(joint["ate_final_m"], abs=0.005)


def test_the_start_up_batch_runs_one_start_per_call_and_the_finish_in_one_more(monkeypatch):
    """No process() call holds the stream for the whole batch (issue 26): its starts (the
    initialiser's anchors, then each offset start) come one per keyframe, the joint LM's
    finish in a call of its own; the records that came meanwhile are in the window after it
    and the estimate is finite throughout."""
    import rosam.smoother.startup as S

    solves, finishes = [], []
    real_alt, real_lm = S.solve_by_alternation, S.levenberg_marquardt
    monkeypatch.setattr(S, "solve_by_alternation", lambda *a, **k: solves.append(1) or real_alt(*a, **k))
    monkeypatch.setattr(S, "levenberg_marquardt", lambda *a, **k: finishes.append(1) or real_lm(*a, **k))
    src = open_source("sim:loop?seed=1&range_scale=1.07&range_offset=0.5&duration_s=60", Config())
    sm = Smoother(SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    per_call = []
    for ev in src:
        n0, f0 = len(solves), len(finishes)
        sm.process(ev)
        if len(solves) + len(finishes) > n0 + f0:
            per_call.append((len(solves) - n0, len(finishes) - f0))
        e = sm.estimate()
        assert e is None or np.all(np.isfinite(e.pose))
    sm.finish()
    assert per_call == [(1, 0), (1, 0), (1, 0), (0, 1)]  # three starts, then the finish
    extra = sm.stats.extra
    assert len(extra["startup_offset_starts"]) == 2 and extra["updates"] > 0
    assert sm.window.isam is not None


def test_a_stream_that_ends_during_the_start_up_batch_finishes_it_in_finish(monkeypatch):
    import rosam.smoother.startup as S

    solves = []
    real_alt = S.solve_by_alternation
    monkeypatch.setattr(S, "solve_by_alternation", lambda *a, **k: solves.append(1) or real_alt(*a, **k))
    src = open_source("sim:loop?seed=1&range_scale=1.07&range_offset=0.5&duration_s=60", Config())
    sm = Smoother(SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    for ev in src:
        sm.process(ev)
        if solves:  # the first start ran: the stream ends here
            break
    assert sm.startup.active
    sm.finish()
    assert not sm.startup.active and len(solves) == 3 and sm.window.isam is not None
    assert np.all(np.isfinite(sm.final_trajectory().poses))


def test_a_defect_inside_the_start_up_batch_is_counted_and_the_window_starts(monkeypatch):
    """An exception that is not a solver's, raised between the batch's calls, ends the batch
    (counted as an internal error, the estimate kept) instead of leaving a dead batch that
    every later keyframe would trip on."""
    import rosam.smoother.startup as S

    calls = []

    def broken(*a, **k):
        calls.append(1)
        if len(calls) == 2:  # the second start
            raise TypeError("a defect")
        return real(*a, **k)

    real = S.solve_by_alternation
    monkeypatch.setattr(S, "solve_by_alternation", broken)
    src = open_source("sim:loop?seed=1&range_scale=1.07&range_offset=0.5&duration_s=60", Config())
    sm = Smoother(SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    for ev in src:
        sm.process(ev)
    sm.finish()
    assert sm.stats.extra["internal_errors"] == 1 and "TypeError: a defect" in sm.stats.extra["error_messages"][0]
    assert not sm.startup.active and sm.window.isam is not None and sm.stats.extra["updates"] > 10
    assert np.all(np.isfinite(sm.final_trajectory().poses))
