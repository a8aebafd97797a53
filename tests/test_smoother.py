"""The rosam smoother end to end: never NaN, recovery from a solver failure, known anchors,
the sim with NLOS outliers, and the Plaza2 targets of issue 4 (online <= 0.50 m, final
<= 0.40 m, refined <= 0.30 m, from no anchor knowledge, ranges self-calibrated)."""
import math

import numpy as np
import pytest

from rosam.config import Config
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext, KnownAnchor
from rosam.metrics import run_metrics
from rosam.runner import run_estimators
from rosam.smoother.config import RangeConfig, SmootherConfig
from rosam.smoother.smoother import Smoother
from rosam.sources import open_source

def FINE(**sections):
    """The smoother's config for these 5 cm ranges (range sigma 0.1 m), sections overridden."""
    from rosam.config import merge
    return merge(SmootherConfig(range=RangeConfig(sigma=0.1)), sections)


ANCHORS = {"a": (0.0, 0.0), "b": (12.0, 0.0), "c": (12.0, 12.0), "d": (0.0, 12.0)}


def circle_events(duration=80.0, seed=0, outliers=0.0, nan_every=0):
    """A robot on a 5 m circle inside four anchors: 10 Hz odometry, 4 Hz ranges."""
    rng = np.random.default_rng(seed)
    v, w, dt = 0.8, 0.16, 0.1
    x, y, th = 6.0, 1.0, 0.0
    events, truth = [], []
    t, n = 0.0, 0
    ids = list(ANCHORS)
    while t < duration:
        t = round(t + dt, 6)
        th_mid = th + 0.5 * w * dt
        x, y, th = x + v * dt * math.cos(th_mid), y + v * dt * math.sin(th_mid), th + w * dt
        truth.append((t, x, y, th))
        events.append(OdometryEvent.unicycle(t, v * dt * (1 + rng.normal(0, 0.01)), w * dt + rng.normal(0, 0.002)))
        if n % 2 == 0:
            for k in range(2):
                a = ids[(n // 2 * 2 + k) % 4]
                r = math.hypot(x - ANCHORS[a][0], y - ANCHORS[a][1]) + rng.normal(0, 0.05)
                if rng.random() < outliers:
                    r += rng.uniform(1.0, 5.0)
                if nan_every and n % nan_every == 0:
                    r = float("nan")
                events.append(RangeEvent(t + 0.01 * (k + 1), a, r))
        n += 1
    return events, np.array(truth)


def feed(sm, events):
    for ev in events:
        sm.process(ev)
        e = sm.estimate()
        if e is not None:
            assert np.all(np.isfinite(e.pose)), "the smoother emitted a non-finite pose"
            assert e.cov is None or np.all(np.isfinite(e.cov))
    sm.finish()


def position_rmse(traj, truth):
    gx = np.interp(traj.t, truth[:, 0], truth[:, 1])
    gy = np.interp(traj.t, truth[:, 0], truth[:, 2])
    return float(np.sqrt(np.mean((traj.xy[:, 0] - gx) ** 2 + (traj.xy[:, 1] - gy) ** 2)))


def test_unknown_anchors_are_found_and_the_path_follows_truth():
    events, truth = circle_events()
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:])))
    feed(sm, events)
    assert sm.stats.extra["anchors_initialised"] == 4
    # start pose is the truth and odometry fixes the heading, so no alignment is needed
    assert position_rmse(sm.final_trajectory(), truth) < 0.3
    for a, est in sm.estimate().anchors.items():
        assert np.linalg.norm(est.xy - ANCHORS[a]) < 0.5
        assert est.cov is not None and np.all(np.isfinite(est.cov))


def test_bad_values_never_raise_nor_give_nan():
    events, truth = circle_events(duration=40.0, nan_every=7)
    events.insert(50, RangeEvent(events[49].t, "a", -3.0))
    events.insert(60, OdometryEvent.unicycle(events[59].t, float("inf"), 0.0))
    events.insert(70, RangeEvent(events[69].t - 5.0, "b", 4.0))  # older than the last event
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:])))
    feed(sm, events)
    assert sm.stats.events_dropped >= 1
    assert sm.stats.extra["invalid_events"] >= 3
    e = sm.estimate()
    assert e is not None and np.all(np.isfinite(e.pose))
    tr = sm.final_trajectory()
    assert position_rmse(tr, truth) < 0.5
    assert len(tr) > 0 and np.all(np.isfinite(tr.poses))


def test_recovers_from_a_forced_solver_failure(monkeypatch):
    events, truth = circle_events()
    calls = {"n": 0}
    from rosam.smoother.window import Window
    real = Window.solver_update

    def flaky(self, graph, values, stamps):
        calls["n"] += 1
        if calls["n"] in (40, 41):  # fail twice in a row: also the first rebuild attempt
            raise RuntimeError("Indeterminant linear system detected (forced by the test)")
        return real(self, graph, values, stamps)

    monkeypatch.setattr(Window, "solver_update", flaky)
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:])))
    feed(sm, events)
    assert sm.stats.solver_recoveries == 1
    assert sm.stats.extra["internal_errors"] == 0
    tr = sm.final_trajectory()
    assert tr.t[-1] == pytest.approx(truth[-1, 0], abs=0.2)  # the trajectory was not lost
    assert position_rmse(tr, truth) < 0.3


def test_known_anchors_are_used():
    events, truth = circle_events(duration=40.0)
    known = tuple(KnownAnchor(a, x, y, 0.05) for a, (x, y) in ANCHORS.items())
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:]), known_anchors=known))
    feed(sm, events)
    # no waiting for multilateration, only for the start check's startup.heading_after_m of
    # motion (1.5 m, 2 s here): the stated start pose is judged against the known anchors
    assert sm.stats.extra["startup_s"] < 3.0
    assert "start_pose_contradicted" not in sm.stats.extra and "start_check" in sm.stats.extra
    assert position_rmse(sm.final_trajectory(), truth) < 0.2


def test_ranges_without_odometry_with_known_anchors():
    events, truth = circle_events(duration=40.0)
    ranges = [e for e in events if isinstance(e, RangeEvent)]
    known = tuple(KnownAnchor(a, x, y, 0.05) for a, (x, y) in ANCHORS.items())
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:]), known_anchors=known))
    feed(sm, ranges)
    assert position_rmse(sm.final_trajectory(), truth) < 0.5


def test_outliers_are_gated_and_refine_updates_the_map():
    events, truth = circle_events(outliers=0.08, seed=3)
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:])))
    feed(sm, events)
    assert sm.stats.ranges_rejected > 0
    before = {a: e.xy.copy() for a, e in sm.estimate().anchors.items()}
    tr = sm.refine()
    assert position_rmse(tr, truth) < 0.3
    after = sm.estimate().anchors
    assert any(np.linalg.norm(after[a].xy - before[a]) > 1e-6 for a in before)


def _run(spec, config=None):
    src = open_source(spec, Config())
    sm = Smoother(config or SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    res = run_estimators(src, {"rosam": sm}, refine=True)
    return run_metrics(res)["estimators"]["rosam"]


@pytest.mark.parametrize("seed", [0, 7])
def test_sim_nlos_unknown_anchors(seed):
    m = _run(f"sim:nlos?seed={seed}")
    assert m["ate_final_m"] < 0.1
    assert max(m["anchor_error_m"].values()) < 0.3
    assert m["ranges_rejected"] > 0


@pytest.mark.slow
def test_plaza2_targets_from_no_anchor_knowledge():
    m = _run("plaza2")
    assert m["ate_online_m"] <= 0.50
    assert m["ate_final_m"] <= 0.40
    assert m["ate_refined_m"] <= 0.30
    assert 1.0 < m["calibration"]["scale"] < 1.15  # learnt from the data, never given
    assert m["solver_recoveries"] == 0


def test_without_history_nothing_grows_with_the_log_and_the_estimate_is_the_same():
    events, truth = circle_events(duration=120.0)
    ctx = dict(start_pose=tuple(truth[0, 1:]))
    kept = Smoother(FINE(), EstimatorContext(**ctx))
    live = Smoother(FINE(), EstimatorContext(**ctx, finite=False))
    feed(kept, events)
    feed(live, events)
    assert len(kept.log.ranges) > 500 and len(kept.log.betweens) > 200
    # an infinite source keeps only the window's records
    assert live.log.ranges == [] and live.log.betweens == [] and live.log.refine_only == []
    window_kf = live.cfg.window.lag_s / live.cfg.window.keyframe_s
    assert len(live.window.betweens) <= window_kf + 2
    assert all(r.k >= live.window.lo for r in live.window.range_recs)
    assert len(live.window.range_recs) < 0.2 * len(kept.log.ranges)
    assert sum(len(b) for b in live.anchors.buffer.values()) == 0
    a, b = kept.final_trajectory(), live.final_trajectory()
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-9)
    assert live.refine() is not None and live.stats.extra["refine"].startswith("skipped")
    off = Smoother(FINE(refine=dict(keep_history=False)), EstimatorContext(**ctx))
    feed(off, events[:300])
    assert off.log.ranges == []


def test_fast_refine_lands_where_the_joint_custom_factor_solve_does():
    events, truth = circle_events(outliers=0.05, seed=5)
    out = {}
    for method in ("alternating", "custom"):
        sm = Smoother(FINE(refine=dict(method=method)),
                      EstimatorContext(start_pose=tuple(truth[0, 1:])))
        feed(sm, events)
        out[method] = (sm.refine(), sm.calibration(), sm.estimate().anchors)
    (ta, ca, aa), (tc, cc, ac) = out["alternating"], out["custom"]
    assert np.max(np.abs(ta.xy - tc.xy)) < 0.01
    assert ca.scale == pytest.approx(cc.scale, abs=1e-3) and ca.offset == pytest.approx(cc.offset, abs=0.01)
    for a in aa:
        assert np.linalg.norm(aa[a].xy - ac[a].xy) < 0.01
        assert aa[a].cov is not None and np.all(np.isfinite(aa[a].cov))
    assert position_rmse(ta, truth) < 0.3


def _known_run(start_known: bool):
    import dataclasses
    src = open_source("sim:known", Config())
    ctx = EstimatorContext.from_meta(src.meta)
    if not start_known:
        ctx = dataclasses.replace(ctx, start_pose=None)  # as in `rosam live` with `lec` anchors
    sm = Smoother(SmootherConfig(), ctx)
    res = run_estimators(src, {"rosam": sm})
    return src, sm, res, run_metrics(res)["estimators"]["rosam"]


def test_start_pose_from_ranges_to_known_anchors():
    _, _, _, with_start = _known_run(True)
    src, sm, res, m = _known_run(False)
    fix = sm.stats.extra["start_fix"]
    assert fix is not None and fix["n_anchors"] >= 3
    assert m["ate_final_m"] <= max(2.0 * with_start["ate_final_m"], 0.02) and m["ate_final_m"] < 0.1
    assert m["ranges_rejected"] <= with_start["ranges_rejected"] + 5
    # known anchors fix the frame: the online pose is compared unaligned
    gt = src.meta.ground_truth.trajectory
    on = res.runs["rosam"].online.trajectory()
    i = int(np.searchsorted(on.t, gt.t[0] + 20.0))
    err = math.hypot(on.poses[i, 0] - np.interp(on.t[i], gt.t, gt.poses[:, 0]),
                     on.poses[i, 1] - np.interp(on.t[i], gt.t, gt.poses[:, 1]))
    assert err < 0.2
    assert abs(math.remainder(sm.stats.extra["start_heading"] - gt.poses[0, 2], 2 * math.pi)) < 0.3


def test_without_start_pose_nor_known_anchors_the_origin_is_the_frame():
    events, truth = circle_events(duration=30.0)
    sm = Smoother(FINE(), EstimatorContext())
    feed(sm, events)
    assert "start_fix" not in sm.stats.extra
    np.testing.assert_allclose(sm.final_trajectory().poses[0], [0.0, 0.0, 0.0], atol=0.05)


def test_no_fix_in_time_starts_at_the_anchors_centroid_and_never_raises():
    events, truth = circle_events(duration=60.0)
    known = tuple(KnownAnchor(a, x, y, 0.05) for a, (x, y) in ANCHORS.items())
    only_two = [e for e in events if not isinstance(e, RangeEvent) or e.anchor in ("a", "b")]
    sm = Smoother(FINE(startup=dict(fix_max_wait_s=5.0)), EstimatorContext(known_anchors=known))
    feed(sm, only_two)
    assert sm.stats.extra["start_fix"] is None
    assert len(sm.final_trajectory()) > 0 and np.all(np.isfinite(sm.final_trajectory().poses))


def test_straight_start_far_from_anchors_holds_the_calibration_until_the_path_bends():
    # Sweep F1: the robot starts driving straight along the edge of an 80 m field, 80 m from
    # two anchors; with the range scale and offset free from the start, the window drifted
    # into a scaled/offset basin (online ATE 62 m, anchors 26 m off, offset +30 m).
    src = open_source("sim:loop?seed=2&field_size=80&speed=1.5&duration_s=300", Config())
    sm = Smoother(SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    m = run_metrics(run_estimators(src, {"rosam": sm}, refine=False))["estimators"]["rosam"]
    assert sm.stats.extra["calibration_held_at_startup"] is True
    assert "calibration_released_at_s" in sm.stats.extra  # freed once the path turned
    assert m["ate_online_m"] < 0.5
    assert m["anchor_rmse_m"] < 0.3
    assert abs(m["calibration"]["scale"] - 1.0) < 0.02


def _refined(overrides):
    events, truth = circle_events(duration=60.0)
    sm = Smoother(FINE(refine=overrides), EstimatorContext(start_pose=tuple(truth[0, 1:]), finite=True))
    feed(sm, events)
    return sm, sm.refine(), truth


def test_refine_stops_at_its_work_budget_deterministically_and_never_raises_the_cost():
    # A budget of work (factor linearisations), not of wall time: the batch stops at the same
    # iterate on any machine, so two runs give the same bits.
    full, _, _ = _refined({})
    spent = full.stats.extra["refine_linearisations"]
    assert "refine_out_of_work" not in full.stats.extra and spent > 0
    small = max(1, spent // 4)
    runs = [_refined(dict(max_linearisations=small)) for _ in range(2)]
    for sm, tr, truth in runs:
        assert sm.stats.extra["refine_out_of_work"] is True
        assert "refine_timed_out" not in sm.stats.extra
        assert sm.stats.extra["refine_linearisations"] < spent
        e0, e1 = sm.stats.extra["refine_cost"]
        assert e1 <= e0
        assert np.all(np.isfinite(tr.poses)) and position_rmse(tr, truth) < 0.3
    (a, ta, _), (b, tb, _) = runs
    np.testing.assert_array_equal(ta.poses, tb.poses)
    assert a.stats.extra["refine_cost"] == b.stats.extra["refine_cost"]
    assert a.stats.extra["refine_linearisations"] == b.stats.extra["refine_linearisations"]


def test_refine_stops_at_its_time_safety_net_and_never_raises_the_cost():
    sm, tr, truth = _refined(dict(max_s=1e-9))
    assert sm.stats.extra["refine_timed_out"] is True
    e0, e1 = sm.stats.extra["refine_cost"]
    assert e1 <= e0
    assert np.all(np.isfinite(tr.poses)) and position_rmse(tr, truth) < 0.3


def test_refine_keeps_the_smoothers_estimate_when_the_batch_is_worse(monkeypatch):
    import rosam.smoother.refine as S

    events, truth = circle_events(duration=60.0)
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:]), finite=True))
    feed(sm, events)
    before = sm.final_trajectory().poses.copy()
    anchors = {a: e.xy.copy() for a, e in sm.estimate().anchors.items()}
    real = S.alternating_refine

    def worse(base_graph, values, *args, **kw):  # a batch that lands in a worse place
        out = real(base_graph, values, *args, **kw)
        v = S.gtsam.Values(out[0])
        for j in range(len(anchors)):
            v.update(S.L(j), v.atPoint2(S.L(j)) + np.array([5.0, -3.0]))
        return (v,) + tuple(out[1:])

    monkeypatch.setattr(S, "alternating_refine", worse)
    tr = sm.refine()
    assert "kept the smoother's estimate" in sm.stats.extra["refine"]
    np.testing.assert_allclose(tr.poses, before)
    for a, e in sm.estimate().anchors.items():
        np.testing.assert_allclose(e.xy, anchors[a])


def test_large_range_offset_is_fitted_with_the_right_sign():
    # Sweep F2: anchors multilaterated on uncorrected ranges (+0.5 m offset, 7 % long) led
    # the start-up batch to a neighbouring basin: scale 0.99, offset -0.51, anchors 3.5 m off.
    src = open_source("sim:loop?seed=1&range_scale=1.07&range_offset=0.5", Config())
    sm = Smoother(SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    m = run_metrics(run_estimators(src, {"rosam": sm}, refine=False))["estimators"]["rosam"]
    assert m["calibration"]["scale"] == pytest.approx(1.07, abs=0.01)
    assert m["calibration"]["offset_m"] == pytest.approx(0.5, abs=0.1)
    assert m["anchor_rmse_m"] < 0.2
    assert m["ate_final_m"] < 0.1


def test_a_wrongly_initialised_anchor_is_detected_and_reinitialised(monkeypatch):
    import dataclasses

    from rosam.metrics import align_rigid_2d
    from rosam.smoother.anchor_init import AnchorInitializer

    real = AnchorInitializer.try_initialize

    def wrong(self, anchor):
        # Anchor c joins late (in the incremental phase) 10 m from where it is, as a wrong
        # basin of a nearly straight start would put it.
        res = real(self, anchor)
        if res is None or anchor != "c":
            return res
        if len(self._tracks["c"].r) < 120:
            return None
        return dataclasses.replace(res, xy=np.array([18.0, 4.0]))

    monkeypatch.setattr(AnchorInitializer, "try_initialize", wrong)
    events, truth = circle_events(duration=120.0)
    sm = Smoother(FINE(), EstimatorContext(start_pose=tuple(truth[0, 1:])))
    feed(sm, events)
    assert sm.stats.extra.get("anchors_reinitialised", 0) >= 1
    assert sm.stats.solver_recoveries == 0
    ids = sorted(ANCHORS)
    est = np.array([sm.estimate().anchors[a].xy for a in ids])
    ref = np.array([ANCHORS[a] for a in ids])
    err = np.linalg.norm(align_rigid_2d(est, ref).apply(est) - ref, axis=1)
    assert err.max() < 0.4  # without the re-check: c 8 m off, the others up to 3.8 m

    monkeypatch.setattr(AnchorInitializer, "try_initialize", real)


def test_alternating_refine_converges_along_the_scale_valley():
    # Block coordinate descent crept along the scale-geometry valley (scale 0.959 -> 0.977 in
    # 12 outer iterations, truth 1.0): refined ATE 0.23 m against the joint solve's 0.03 m.
    src = open_source("sim:loop?seed=2&range_sigma=0.5", Config())
    sm = Smoother(SmootherConfig(), EstimatorContext.from_meta(src.meta, use_known_anchors=False))
    m = run_metrics(run_estimators(src, {"rosam": sm}, refine=True))["estimators"]["rosam"]
    assert m["calibration"]["scale"] == pytest.approx(1.0, abs=0.005)
    assert m["ate_refined_m"] < 0.08
    assert m["anchor_rmse_m"] < 0.1


def test_refine_is_refused_when_a_groups_residuals_are_worse_though_the_joint_cost_fell():
    """Issue 22, item 5: the batch replaces the window's estimate only when the joint cost fell
    and neither the ranges' nor the motion's cost rose beyond its own spread (sqrt(dof / 2))."""
    import gtsam

    from rosam.core.estimator import EstimatorStats
    from rosam.smoother.refine import _cost_improved

    k = gtsam.symbol("x", 0)
    unit = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    motion = gtsam.NonlinearFactorGraph()
    motion.add(gtsam.PriorFactorPoint2(k, np.array([0.0, 0.0]), unit))  # motion: x/2 . x
    full = gtsam.NonlinearFactorGraph(motion)
    for _ in range(8):  # eight "ranges" that want the point at 10: 4 (x - 10)^2, spread sqrt(8 / 2) = 2
        full.add(gtsam.PriorFactorPoint2(k, np.array([10.0, 0.0]), unit))

    def at(x):
        v = gtsam.Values()
        v.insert(k, np.array([x, 0.0]))
        return v

    def judge(x0, x1):
        stats = EstimatorStats()
        return _cost_improved(full, at(x0), at(x1), stats, motion, 8), stats.extra.get("refine", "")

    assert judge(9.5, 9.2) == (True, "")  # joint 46.1 -> 44.9, ranges 1 -> 2.56: within their spread
    ok, why = judge(10.0, 9.0)  # joint 50 -> 44.5, but ranges 0 -> 4
    assert not ok and "range residuals are worse" in why
    ok, why = judge(8.0, 9.0)  # joint 48 -> 44.5, but motion 32 -> 40.5
    assert not ok and "motion residuals are worse" in why
    ok, why = judge(9.0, 11.0)  # joint 44.5 -> 64.5
    assert not ok and "batch cost" in why
