"""The smoother's parts alone, with a handful of events: the track takes the full SE(2)
increment and an event's own covariance, a range's stated sigma; the window's switch to
native range factors lands where the joint calibrated factor does."""
import math

import numpy as np
import pytest

from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext
from rosam.smoother.config import OdometryConfig, WindowConfig
from rosam.smoother.track import Track

from test_smoother import FINE, circle_events, feed, position_rmse


def _track():
    return Track(WindowConfig(), OdometryConfig(), 0.5, np.zeros(3), np.eye(3) * 1e-4)


def _take(tr, ev):
    return list(tr.take(ev))


def test_lateral_motion_moves_the_track_sideways():
    tr = _track()
    for k in range(5):  # a holonomic platform moving left, 0.5 m per event
        _take(tr, OdometryEvent(float(k), 0.0, 0.5 if k else 0.0, 0.0))
    traj = tr.final_trajectory()
    np.testing.assert_allclose(traj.poses[-1], [0.0, 2.0, 0.0], atol=1e-12)


def test_an_events_own_covariance_is_the_step_covariance():
    tr = _track()
    _take(tr, OdometryEvent(0.0, 0.0, 0.0, 0.0))
    cov = ((0.04, 0.0, 0.0), (0.0, 0.09, 0.0), (0.0, 0.0, 0.01))
    _take(tr, OdometryEvent(0.1, 0.0, 0.0, 0.0, cov))  # no motion: the adjoint is the identity
    np.testing.assert_allclose(tr.inc.cov, np.array(cov))


def test_a_ranges_stated_sigma_wins_over_the_configured_one():
    tr = _track()
    _take(tr, OdometryEvent(0.0, 0.0, 0.0, 0.0))
    _take(tr, RangeEvent(0.05, "a", 5.0, sigma=0.03))
    _take(tr, RangeEvent(0.06, "a", 5.0))
    recs = _take(tr, OdometryEvent(0.1, 0.1, 0.0, 0.0))
    sig = [r.sigma for r in recs if hasattr(r, "sigma")]
    assert math.isclose(sig[0], 0.03, rel_tol=1e-6) and math.isclose(sig[1], 0.5, rel_tol=1e-6)


def test_native_range_factors_land_where_the_joint_factor_does():
    from rosam.smoother.smoother import Smoother

    events, truth = circle_events(duration=120.0)
    ctx = dict(start_pose=tuple(truth[0, 1:]))
    # both at the configured range sigma: native once the scale's sigma is below 0.004
    native = Smoother(FINE(range={"sigma_from_data": "report"}), EstimatorContext(**ctx))
    joint = Smoother(FINE(range={"scale_sigma_native": 0.0, "sigma_from_data": "report"}),
                     EstimatorContext(**ctx))  # never switches
    feed(native, events)
    feed(joint, events)
    assert "native_ranges_after_s" in native.stats.extra and "native_ranges_after_s" not in joint.stats.extra
    a, b = native.final_trajectory(), joint.final_trajectory()
    assert abs(position_rmse(a, truth) - position_rmse(b, truth)) < 0.02
    assert abs(native.calibration().scale - joint.calibration().scale) < 0.005
    for k, e in native.estimate().anchors.items():
        assert np.linalg.norm(e.xy - joint.estimate().anchors[k].xy) < 0.1


def test_a_range_over_an_anchor_gets_the_second_order_term_of_its_distance():
    """sigma_eff^2 = sigma^2 + var_t^2 / (2 d^2), var_t the variance across the line of sight:
    checked against the spread of |p - a| sampled with p uncertain by var_t across it."""
    from rosam.smoother.anchors import near_field_sigma

    rng = np.random.default_rng(0)
    sigma, var_t = 0.08, 0.3 ** 2
    assert near_field_sigma(sigma, 50.0, var_t) == pytest.approx(sigma, rel=1e-3)  # far off: the noise
    for d in (0.5, 1.0, 2.0):
        t = rng.normal(0.0, math.sqrt(var_t), 400_000)
        second_order = d + t * t / (2 * d)  # |(d, t)| to second order
        want = math.sqrt(sigma ** 2 + second_order.var())
        assert near_field_sigma(sigma, d, var_t) == pytest.approx(want, rel=0.01)
    assert math.isfinite(near_field_sigma(sigma, 0.0, var_t))  # on the anchor: large, never inf


def test_the_start_up_batch_stops_at_its_work_budget_not_at_a_clock():
    """The start-up batch and its restarts are bounded by factor linearisations, so a busy or
    slow machine stops where this one does: with room, both restarts run; with a budget one
    iteration's worth, none does, and the estimate is still finite and close."""
    from rosam.smoother.smoother import Smoother

    events, truth = circle_events(duration=60.0)
    runs = {}
    for budget in (50000, 1):
        sm = Smoother(FINE(startup={"max_batch_linearisations": budget}),
                      EstimatorContext(start_pose=tuple(truth[0, 1:])))
        feed(sm, events)
        runs[budget] = sm
    room, tight = runs[50000].stats.extra, runs[1].stats.extra
    assert len(room["startup_offset_starts"]) == 2 and "startup_batch_budget_spent" not in room
    assert tight["startup_offset_starts"] == [] and tight["startup_batch_budget_spent"] is True
    assert position_rmse(runs[1].final_trajectory(), truth) < 0.3
    assert position_rmse(runs[50000].final_trajectory(), truth) < 0.3


def test_full_isam2_keeps_the_joint_scale():
    """Nothing is marginalised in full iSAM2, so the native switch (which hands the joint
    calibration's information over as it ages out of the window) never happens there: the
    older ranges and the newer would sit under two different scales."""
    from rosam.smoother.smoother import Smoother

    events, truth = circle_events(duration=120.0)
    ctx = dict(start_pose=tuple(truth[0, 1:]))
    window = Smoother(FINE(range={"sigma_from_data": "report"}), EstimatorContext(**ctx))
    full = Smoother(FINE(range={"sigma_from_data": "report"}, window={"full_isam2": True}), EstimatorContext(**ctx))
    feed(window, events)
    feed(full, events)
    assert "native_ranges_after_s" in window.stats.extra and "native_ranges_after_s" not in full.stats.extra
    assert position_rmse(full.final_trajectory(), truth) <= position_rmse(window.final_trajectory(), truth) + 0.01


def test_keyframes_with_only_odometry_wait_for_a_range():
    """A keyframe that brings only its odometry is solved with the next range (or after
    window.odometry_only_wait_s): its pose is the odometry's meanwhile, its covariance the
    odometry's prediction from the last solved keyframe. Through a 12 s range outage the
    estimates stay with those of a window that solves every keyframe, with fewer updates."""
    from rosam.smoother.smoother import Smoother

    events, truth = circle_events(duration=60.0)
    events = [e for e in events if not (isinstance(e, RangeEvent) and 30.0 <= e.t < 42.0)]
    runs = {}
    for wait in (5.0, 0.0):
        sm = Smoother(FINE(window={"odometry_only_wait_s": wait}), EstimatorContext(start_pose=tuple(truth[0, 1:])))
        online = {}
        for ev in events:
            sm.process(ev)
            e = sm.estimate()
            if isinstance(ev, OdometryEvent) and e is not None:
                online[ev.t] = (e.pose, e.cov)
        sm.finish()
        runs[wait] = sm, online
    (lazy, online), (eager, online0) = runs[5.0], runs[0.0]
    keyframes = lazy.stats.extra["keyframes"]
    assert lazy.stats.extra["updates"] < eager.stats.extra["updates"] - 10
    # the start-up batch takes the first ones, and the window's first update those that came
    # while its starts ran (one a keyframe)
    assert eager.stats.extra["updates"] >= keyframes - 20
    gap = [t for t in online if 30.0 <= t < 42.0]
    for t in gap:
        (p, c), (p0, c0) = online[t], online0[t]
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(c))
        assert np.abs(p - p0).max() < 0.02
        assert np.abs(c - c0).max() < 0.05 * np.abs(c0).max()
    assert abs(position_rmse(lazy.final_trajectory(), truth) - position_rmse(eager.final_trajectory(), truth)) < 0.005


def test_keyframes_waiting_through_a_pause_longer_than_the_lag_leave_cleanly():
    """Ranges stop, then the whole stream pauses for longer than the lag: the keyframes that
    waited are marginalised in the update that takes them, and the window starts after
    them (it used to point at one of them, and the next update failed into a recovery)."""
    import dataclasses

    from rosam.smoother.smoother import Smoother

    events, truth = circle_events(duration=70.0)
    paused, shift = [], 15.0
    for e in events:
        if isinstance(e, RangeEvent) and 27.0 <= e.t < 30.0:
            continue
        paused.append(dataclasses.replace(e, t=round(e.t + shift, 6)) if e.t >= 30.0 else e)
    truth = truth.copy()
    truth[truth[:, 0] >= 30.0, 0] += shift
    rmse = {}
    for wait in (5.0, 0.0):
        sm = Smoother(FINE(window={"odometry_only_wait_s": wait}), EstimatorContext(start_pose=tuple(truth[0, 1:])))
        feed(sm, paused)
        assert sm.stats.solver_recoveries == 0, sm.stats.extra.get("error_messages")
        rmse[wait] = position_rmse(sm.final_trajectory(), truth)
    assert rmse[5.0] < rmse[0.0] + 0.005


def test_carried_covariance_is_the_adjoint_sandwich():
    """motion.carried, written out in floats for the hot path, is Ad(B^-1) S Ad(B^-1)^T."""
    from rosam.smoother.motion import adjoint_inverse, carried

    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        S = A @ A.T
        step = tuple(rng.normal(size=3) * (2.0, 2.0, 1.5))
        J = adjoint_inverse(step)
        want = J @ S @ J.T
        got = carried((S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2]), step)
        np.testing.assert_allclose(got, want[np.triu_indices(3)], rtol=1e-12, atol=1e-12)
