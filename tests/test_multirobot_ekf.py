"""The joint-state EKF of several robots (ekf_baseline.joint, issue 23 item 3): every robot's
block, the shared anchors and the ranges between robots in one state; with one robot the
plain one-robot EKF, figure for figure."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rosam.config import Config
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.source import EstimatorContext, Source
from rosam.estimators import make_estimator
from rosam.multirobot import PerRobot
from rosam.pipeline import run_pipeline
from rosam.sources import open_source

from ekf_baseline.ekf import EKF
from ekf_baseline.joint import JointEKF

SPEC = "sim:multirobot?seed=0&duration_s=60"  # 3 robots, A's start stated, B and C placed
# The margin a robot's joint ATE may exceed its own run by. A robot with a stated start is as
# well determined alone as the four anchors allow; the robots placed beside it share those
# anchors and add their own errors at entry, which can cost it a few per cent (measured on the
# full 180 s runs, seeds 0-2: at worst 1.04x, 2 mm, for a robot whose own run is 0.04-0.07 m;
# the robots placed are up to 3x better than alone). 10 % and 3 mm (the range noise is 80 mm)
# hold that, and a joint EKF that corrupts the map fails it.
REL, ABS_M = 1.10, 0.003


@pytest.fixture(scope="module")
def joint_run():
    return run_pipeline(SPEC, ["ekf"], Config(), refine=False, progress=False)


def test_the_ekf_of_several_robots_is_joint_and_uses_the_ranges_between_them(joint_run):
    run = joint_run.result.runs["ekf"]
    assert isinstance(run.estimator, JointEKF)
    m = joint_run.metrics["estimators"]["ekf"]
    st = m["stats"]
    assert st["inter_robot_ranges_used"] >= 100 and "robot_ranges_dropped" not in st
    assert not st.get("internal_errors") and st["solver_recoveries"] == 0
    assert m["ranges_used"] == sum(m["robots"][r]["ranges_used"] for r in "ABC")
    for r in "ABC":
        assert m["robots"][r]["inter_robot_ranges_used"] >= 50
        assert m["robots"][r]["ranges_rejected"] is not None
    # one frame: all robots under one alignment score about what each scores alone
    worst = max(m["robots"][r]["ate_final_m"] for r in "ABC")
    assert m["ate_final_m"] < 1.5 * worst


def test_each_robot_is_no_worse_than_its_own_ekf_on_the_same_data(joint_run):
    mine = joint_run.metrics["estimators"]["ekf"]["robots"]
    for r in "ABC":
        alone = run_pipeline(f"{SPEC}&robot={r}", ["ekf"], Config(), refine=False, progress=False)
        assert isinstance(alone.result.runs["ekf"].estimator, PerRobot)
        a = alone.metrics["estimators"]["ekf"]
        for key in ("ate_online_m", "ate_final_m"):
            assert mine[r][key] <= a[key] * REL + ABS_M, (r, key, mine[r][key], a[key])


def test_a_robot_without_a_start_is_placed_from_the_anchors_in_the_state(joint_run):
    est = joint_run.result.runs["ekf"].estimator
    for r in "BC":  # no stated start, no known anchors: placed once A has mapped 3 anchors
        extra = est.stats_of(r).extra
        assert extra["placed_after_s"] > 0 and extra["events_unplaced"] > 0
        assert len(joint_run.result.runs["ekf"].robots[r].final) > 0
    assert "placed_after_s" not in est.stats_of("A").extra
    assert "events_unplaced" not in joint_run.metrics["estimators"]["ekf"]["stats"]  # every robot was placed


def test_one_robot_is_the_plain_ekf_figure_for_figure():
    cfg = Config()
    src = open_source("sim:multirobot?seed=0&duration_s=30&robot=B", cfg)
    ctx = EstimatorContext.from_meta(src.meta)
    for robots in (None, ["B"]):
        est = make_estimator("ekf", cfg, ctx, robots)
        assert isinstance(est, PerRobot) and type(est.first) is EKF
    wrapped = run_pipeline(src, ["ekf"], cfg, refine=False, progress=False).result.runs["ekf"]
    bare = EKF(cfg.ekf, ctx)
    for ev in src:
        bare.process(ev)
    bare.finish()
    np.testing.assert_array_equal(bare.final_trajectory().poses, wrapped.final.poses)
    assert bare.stats.as_dict() == wrapped.estimator.stats.as_dict()


def _events(spec="sim:multirobot?seed=1&n_robots=2&duration_s=40"):
    src = open_source(spec, Config())
    return src, list(src)


def _run(src, events, robots=None):
    j = JointEKF(Config().ekf, EstimatorContext.from_meta(src.meta), robots or src.meta.robots)
    for ev in events:
        j.process(ev)
    j.finish()
    return j


def _finite(j, r):
    est = j.estimate_of(r)
    return est is not None and np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.cov))


def test_bad_input_of_several_robots_is_counted_never_fatal():
    src, events = _events()
    t = events[len(events) // 2].t
    events += [RobotRangeEvent(t, "A", "ghost", 3.0), RobotRangeEvent(t, "ghost", "A", 3.0),
               RobotRangeEvent(t, "A", "A", 0.0), RobotRangeEvent(t, "A", "B", math.nan),
               RobotRangeEvent(t, "A", "B", -1.0), RobotRangeEvent(t, "A", "B", 1e9),
               RobotRangeEvent(t, "A", "B", 4.0, sigma=math.inf), RobotRangeEvent(math.nan, "A", "B", 4.0)]
    b_odometry = [i for i, e in enumerate(events) if isinstance(e, OdometryEvent) and e.robot == "B"]
    events[b_odometry[3]] = dataclasses.replace(events[b_odometry[3]], dx=math.nan)  # while B waits to be placed
    events.sort(key=lambda e: (e.t if math.isfinite(e.t) else 0.0))
    j = _run(src, events)
    st = j.stats.extra
    assert st["inter_robot_ranges_waiting"] >= 3 and st["inter_robot_ranges_rejected"] >= 3
    assert j.stats.events_dropped >= 1 and j.stats.solver_recoveries == 0
    assert j.robots() == ["A", "B"] and all(_finite(j, r) for r in "AB")
    assert j.estimate_of("ghost") is None and len(j.final_trajectory_of("ghost")) == 0


def test_a_robot_without_odometry_and_one_that_appears_late():
    """B has no odometry (a tag: the constant-velocity model, placed without a heading); C
    comes 20 s into the stream, unannounced."""
    src, events = _events("sim:multirobot?seed=2&n_robots=3&duration_s=60")
    events = [e for e in events if not (isinstance(e, OdometryEvent) and e.robot == "B")]
    events = [e for e in events if getattr(e, "robot", None) != "C" or e.t >= 20.0]
    j = _run(src, events, robots=["A", "B"])
    assert j.robots() == ["A", "B", "C"]
    for r in "ABC":
        assert _finite(j, r), r
        tr = j.final_trajectory_of(r)
        assert len(tr) > 0 and np.all(np.isfinite(tr.poses))
    assert j.final_trajectory_of("C").t[0] >= 20.0
    assert not j.stats.extra.get("events_unplaced")


def test_a_robot_never_placed_is_counted():
    """Ranges only to anchors the state never gets: B waits, counted, never estimated."""
    src, events = _events()
    events = [dataclasses.replace(e, anchor="X" + e.anchor) if isinstance(e, RangeEvent) and e.robot == "B" else e
              for e in events]
    events = [e for e in events if not (isinstance(e, RangeEvent) and e.robot == "A")]  # A maps no anchor
    j = _run(Source(src.meta, events), events)
    assert j.estimate_of("B") is None and j.stats.extra["events_unplaced"] > 0
    assert j.stats_of("B").extra["events_unplaced"] == j.stats.extra["events_unplaced"]
    assert _finite(j, "A")
