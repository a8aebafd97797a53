"""Do no harm: the EKF notices ranges that disagree with its odometry (NIS windows against the
chi-square, survey fits against a stated range sigma), leans on odometry, and says so in its
stats and its estimate's ``pending``. Every random generator is seeded."""
from __future__ import annotations

import math

import numpy as np

from ekf_baseline.config import EKFConfig
from ekf_baseline.consistency import CHI2_1_MEDIAN, RangeConsistency
from ekf_baseline.ekf import EKF
from rosam.core import se2
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext, KnownAnchor


def test_consistent_nis_passes_and_a_persistent_disagreement_suspends():
    rng = np.random.default_rng(0)
    mon = RangeConsistency(window=30, median_ratio_max=3.0, persist=2)
    for y in rng.normal(size=600):
        mon.add("a", y, y * y)  # NIS of a consistent filter: chi-square, 1 dof
    assert not mon.suspended("a")
    for y in rng.normal(scale=4.0, size=30):  # ranges 4x noisier than the filter says
        mon.add("b", y, y * y)
    assert not mon.suspended("b")  # one failed window is not yet persistent
    for y in rng.normal(scale=4.0, size=30):
        mon.add("b", y, y * y)
    assert mon.suspended("b")
    rep = mon.report()
    assert rep["leaning_on_odometry"] == ["b"] and rep["anchors"]["b"]["inconsistent_windows"] == 2
    assert rep["anchors"]["a"]["inconsistent_windows"] == 0
    assert abs(rep["nis_median_expected"] - CHI2_1_MEDIAN) < 1e-9


def test_a_suspended_anchor_comes_back_when_its_ranges_agree_again():
    rng = np.random.default_rng(1)
    mon = RangeConsistency(window=30, median_ratio_max=3.0, persist=2)
    for y in rng.normal(scale=5.0, size=60):
        mon.add("a", y, y * y)
    assert mon.suspended("a")
    for y in rng.normal(size=30):
        mon.add("a", y, y * y)
    assert not mon.suspended("a")
    assert mon.report()["anchors"]["a"]["ranges_suspended"] == 30


def _drive(n=600, dt=0.1, v=1.0, w=0.15, cov=None):
    """A circle driven exactly by noise-free odometry: the truth is dead reckoning."""
    pose, poses, events = np.zeros(3), [], []
    for k in range(1, n + 1):
        u = (v * dt, 0.0, w * dt)
        pose = se2.compose(pose, u)
        events.append(OdometryEvent(k * dt, *u, cov=cov))
        poses.append(pose.copy())
    return events, np.array(poses)


def _run(ekf, odom, poses, anchors, sigma_stated, noise, scale=1.0, seed=0):
    rng = np.random.default_rng(seed)
    errs = []
    for ev, p in zip(odom, poses):
        ekf.process(ev)
        for aid, xy in anchors.items():
            r = scale * math.hypot(p[0] - xy[0], p[1] - xy[1]) + rng.normal(0.0, noise)
            ekf.process(RangeEvent(ev.t, aid, r, sigma=sigma_stated))
        errs.append(math.hypot(*(ekf.x[:2] - p[:2])))
    return float(np.sqrt(np.mean(np.square(errs))))


def test_ranges_that_disagree_with_odometry_are_leaned_off():
    """A known anchor whose ranges are 10 % long against a stated 0.05 m sigma, odometry that
    states a tight covariance and is exact: without the monitor the robot is dragged off its
    odometry; with it, the anchor is suspended while its ranges disagree. (The factor the
    filter learns on the stated sigma, 3.8 here, explains part of the bias as noise, so the
    monitor suspends fewer ranges than when the statement was taken at its word: 180, was 300+.)"""
    odom, poses = _drive(n=1200, cov=((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-6)))
    anchors = {"A": (5.0, 12.0)}
    ctx = EstimatorContext(start_pose=(0.0, 0.0, 0.0), known_anchors=(KnownAnchor("A", 5.0, 12.0, 0.05),))
    off = EKFConfig()
    off.consistency.enabled = False
    off.calibration.mode = "off"
    on = EKFConfig()
    on.calibration.mode = "off"
    for c in (off, on):
        # the monitor alone: the learnt odometry factor leans off these ranges too (without
        # the monitor it takes the error from 1.53 to 1.06 m), which would hide what this shows
        c.noise.odometry_factor_adaptive = False
    ekf_off, ekf_on = EKF(off, ctx), EKF(on, ctx)
    err_off = _run(ekf_off, odom, poses, anchors, 0.05, 0.05, scale=1.1)
    err_on = _run(ekf_on, odom, poses, anchors, 0.05, 0.05, scale=1.1)
    ekf_on.finish()
    rep = ekf_on.stats.extra["range_consistency"]["anchors"]["A"]
    assert rep["suspensions"] >= 1 and rep["ranges_suspended"] > 100
    assert rep["positive_share"] > 0.8  # the disagreement is one-sided: a bias, shown
    assert err_on < 0.7 * err_off


def test_consistent_ranges_are_not_suspended():
    odom, poses = _drive()
    anchors = {"A": (5.0, 12.0), "B": (-6.0, 3.0)}
    ctx = EstimatorContext(start_pose=(0.0, 0.0, 0.0),
                           known_anchors=(KnownAnchor("A", 5.0, 12.0, 0.05), KnownAnchor("B", -6.0, 3.0, 0.05)))
    ekf = EKF(EKFConfig(), ctx)
    err = _run(ekf, odom, poses, anchors, 0.1, 0.1)
    ekf.finish()
    rep = ekf.stats.extra["range_consistency"]
    assert rep["leaning_on_odometry"] == [] and all(a["suspensions"] == 0 for a in rep["anchors"].values())
    assert err < 0.2


def test_a_survey_weighs_ranges_noisier_than_stated_by_the_data():
    """Ranges stating 0.1 m but 1 m noisy: the statement is a prior, not the truth. The survey
    fit's spread (about 1 m) is noted against it, the anchor joins all the same, and the filter
    weighs the ranges by the data's factor (about 10), not at 0.1 m; honest ones join too."""
    odom, poses = _drive(n=1200)
    anchors = {"7": (4.0, 9.0)}
    ctx = EstimatorContext(start_pose=(0.0, 0.0, 0.0))
    ekf = EKF(EKFConfig(), ctx)
    _run(ekf, odom, poses, anchors, 0.1, 1.0)
    est = ekf.estimate()
    assert "7" in est.anchors and est.pending == {}
    ekf.finish()
    assert any("stated 0.1 m is optimistic" in n for n in ekf.stats.extra["stated_sigma_notes"])
    assert 5.0 < ekf.stats.extra["stated_sigma_factor"] < 20.0
    honest = EKF(EKFConfig(), ctx)
    _run(honest, odom, poses, anchors, 0.1, 0.1)
    assert "7" in honest.estimate().anchors and honest.estimate().pending == {}


def test_pending_says_an_anchor_is_collecting_ranges():
    ekf = EKF(EKFConfig(), EstimatorContext(start_pose=(0.0, 0.0, 0.0)))
    ekf.process(OdometryEvent(0.1, 0.1, 0.0, 0.0))
    ekf.process(RangeEvent(0.1, "3", 5.0))
    assert ekf.estimate().pending == {"3": "collecting ranges (1 of 20)"}


def test_known_priors_widen_the_gate_so_it_keeps_most_ranges():
    """Beacons with priors 0.5 m off (stated sigma 0.5 m), ranges stating 0.05 m: the gate's S
    holds the prior's covariance, so the ranges are used (not two thirds rejected), the
    robot stays within the priors' error and nothing is suspended."""
    rng = np.random.default_rng(3)
    truth = {"A": (6.0, 10.0), "B": (-7.0, 4.0), "C": (3.0, -5.0)}
    offsets = rng.normal(0.0, 0.5, size=(3, 2))
    priors = tuple(KnownAnchor(a, x + dx, y + dy, 0.5) for (a, (x, y)), (dx, dy) in zip(truth.items(), offsets))
    odom, poses = _drive(n=1200)
    ekf = EKF(EKFConfig(), EstimatorContext(start_pose=(0.0, 0.0, 0.0), known_anchors=priors))
    err = _run(ekf, odom, poses, truth, 0.05, 0.05)
    ekf.finish()
    st = ekf.stats
    assert st.ranges_rejected < 0.1 * (st.ranges_used + st.ranges_rejected)
    assert st.extra["range_consistency"]["leaning_on_odometry"] == []
    # the priors are the map's frame: the robot is no further off than they are
    assert err < float(np.sqrt(np.mean(np.sum(offsets ** 2, axis=1))))


def test_goats_noise_is_stated_and_its_ranges_weighed_by_the_data():
    """End to end on pyfg:goats_15 (gtsam wheel): each EDGE_SE2 covariance is the step's Q,
    each EDGE_RANGE variance the range's stated R; its ranges spread far more than that, so the
    survey notes the statement as optimistic and the filter multiplies R by the data's factor."""
    from rosam.config import load_config
    from rosam.core.events import OdometryEvent as Odo
    from rosam.sources import open_source

    src = open_source("pyfg:goats_15", load_config(None))
    ekf = EKF(EKFConfig(), EstimatorContext.from_meta(src.meta))
    dr, checked = np.array(ekf.x[:3]), False
    for ev in src:
        if isinstance(ev, Odo):
            P0, theta = ekf.P[:3, :3].copy(), float(ekf.x[2])
            ekf.process(ev)
            dr = se2.compose(dr, (ev.dx, ev.dy, ev.dtheta))
            if not checked and ev.cov is not None:
                # linearised: the step adds F P F^T - P (heading terms) + G cov G^T
                c, s = math.cos(theta), math.sin(theta)
                G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                stated = G @ ev.cov_matrix() @ G.T
                grown = ekf.P[:3, :3] - P0
                assert np.allclose(grown[2, 2], stated[2, 2]) and grown[0, 0] >= stated[0, 0] - 1e-12
                checked = True
        else:
            assert ev.sigma == 0.75  # the file's variance 0.5625, as a sigma
            ekf.process(ev)
    assert checked
    ekf.finish()
    assert ekf.estimate().anchors  # beacons joined, weighed by what their ranges show
    assert any("stated 0.75 m is optimistic" in n for n in ekf.stats.extra["stated_sigma_notes"])
    assert 1.5 < ekf.stats.extra["stated_sigma_factor"] < 10.0
