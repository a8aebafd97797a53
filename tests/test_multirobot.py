"""Several robots in one stream (issue 23): events name their robot, estimators without a joint
form run one copy per robot (rosam.multirobot.PerRobot), and the runner, metrics and results
folder keep every robot apart: each robot scored alone, all of them under one alignment."""
from __future__ import annotations

import dataclasses
import heapq
import json

import numpy as np
import pytest

from rosam.config import Config
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.source import GroundTruth, Source, SourceMeta
from rosam.multirobot import PerRobot
from rosam.pipeline import run_pipeline
from rosam.results import robot_file_id, summary_text
from rosam.sources import open_source


def _named(events, robot):
    for ev in events:
        yield dataclasses.replace(ev, robot=robot)


def two_robots(spec_a="sim:default?seed=1&duration_s=40", spec_b="sim:default?seed=2&duration_s=40",
               robot_ranges=0, announced=True):
    """Two sims as robots A and B of one stream (time-merged), each with its own truth; the
    anchors of A are the stream's truth (B's share ids with other positions, which a per-robot
    estimate never mixes). ``robot_ranges``: that many robot-to-robot ranges to drop.
    ``announced`` False: the robots are not named before the stream (every estimator then runs
    one copy per robot, as for a live module's tags)."""
    cfg = Config()
    a, b = open_source(spec_a, cfg), open_source(spec_b, cfg)
    events = list(heapq.merge(_named(a, "A"), _named(b, "B"), key=lambda e: e.t))
    t = [e.t for e in events]
    for i in range(robot_ranges):
        events.append(RobotRangeEvent(t[0] + (t[-1] - t[0]) * (i + 0.5) / robot_ranges, "A", "B", 5.0))
    events.sort(key=lambda e: e.t)
    gt = GroundTruth(a.meta.ground_truth.trajectory.__class__.empty(), dict(a.meta.ground_truth.anchors),
                     robots={"A": a.meta.ground_truth.trajectory, "B": b.meta.ground_truth.trajectory})
    meta = SourceMeta("two", start_pose=a.meta.start_pose, ground_truth=gt, robots=["A", "B"] if announced else [],
                      start_poses={"A": a.meta.start_pose, "B": b.meta.start_pose})
    return Source(meta, events), a, b


def test_one_robot_wrapped_is_the_estimator_itself():
    src = open_source("sim:default?seed=3&duration_s=30", Config())
    wrapped = run_pipeline(src, ["ekf", "deadreckoning"], Config(), refine=False, progress=False)
    for name in ("ekf", "deadreckoning"):
        run = wrapped.result.runs[name]
        assert isinstance(run.estimator, PerRobot) and run.estimator.robots() == [None]
        assert run.robots == {} and "robots" not in wrapped.metrics["estimators"][name]
    from ekf_baseline.ekf import EKF
    from rosam.core.source import EstimatorContext
    from rosam.runner import run_estimators
    bare = run_estimators(src, {"ekf": EKF(Config().ekf, EstimatorContext.from_meta(src.meta))})
    np.testing.assert_array_equal(bare.runs["ekf"].final.poses, wrapped.result.runs["ekf"].final.poses)
    np.testing.assert_array_equal(bare.runs["ekf"].online.trajectory().poses,
                                  wrapped.result.runs["ekf"].online.trajectory().poses)


def test_each_robot_scores_what_it_scores_alone(tmp_path):
    """Robots not named before the stream: the EKF too runs one copy per robot (its joint form
    needs the robots named; test_multirobot_ekf.py), each scoring what it scores alone."""
    src, a, b = two_robots(robot_ranges=7, announced=False)
    res = run_pipeline(src, ["ekf", "deadreckoning"], Config(), out=tmp_path / "out", refine=False, progress=False)
    m = res.metrics["estimators"]
    alone = {r: run_pipeline(s, ["ekf", "deadreckoning"], Config(), refine=False, progress=False).metrics["estimators"]
             for r, s in (("A", a), ("B", b))}
    for name in ("ekf", "deadreckoning"):
        assert set(m[name]["robots"]) == {"A", "B"}
        for r in ("A", "B"):
            for key in ("ate_online_m", "ate_final_m", "ranges_used", "ranges_rejected"):
                assert m[name]["robots"][r][key] == pytest.approx(alone[r][name][key], rel=1e-12), (name, r, key)
            assert m[name]["robots"][r]["inter_robot_ranges_used"] == 0
        assert m[name]["stats"]["robot_ranges_dropped"] == 7
        assert m[name]["ate_over"] == "all robots, one alignment"
        # one alignment for both: at least each robot's own RMS (an own alignment fits better)
        own = np.sqrt(np.mean([m[name]["robots"][r]["ate_final_m"] ** 2 for r in "AB"]))
        assert m[name]["ate_final_m"] >= own * 0.999
    assert m["ekf"]["ranges_used"] == alone["A"]["ekf"]["ranges_used"] + alone["B"]["ekf"]["ranges_used"]
    out = tmp_path / "out"
    for r in "AB":
        for suffix in ("", "_online"):
            assert (out / f"trajectory_ekf_robot_{r}{suffix}.tum").stat().st_size > 0
    assert json.loads((out / "metrics.json").read_text())["estimators"]["ekf"]["robots"]["B"]["ate_final_m"] > 0
    text = summary_text(res.metrics)
    assert "robot A" in text and "robot B" in text and "one alignment" in text


def test_robot_file_ids_are_safe_and_distinct():
    assert robot_file_id("A") == "A" and robot_file_id(None) == "default"
    assert robot_file_id("/r1/uwb") != robot_file_id("_r1_uwb") and "/" not in robot_file_id("/r1/uwb")


def test_a_robot_that_appears_late_gets_its_own_estimate():
    """Robot B's first event comes after 30 s of A's: it is built then, from its own start."""
    src, _, _ = two_robots()
    late = [e if e.robot == "A" else dataclasses.replace(e, t=e.t + 30.0) for e in src]
    late.sort(key=lambda e: e.t)
    meta = dataclasses.replace(src.meta, robots=[])  # not announced: found in the stream
    meta.ground_truth = None
    res = run_pipeline(Source(meta, late), ["deadreckoning"], Config(), refine=False, progress=False)
    run = res.result.runs["deadreckoning"]
    assert run.estimator.robots() == ["A", "B"]
    assert len(run.robots["B"].online) > 0 and run.robots["B"].online.trajectory().t[0] >= 30.0


def shared_field(duration_s=40, n_robot_ranges=150, robot_sigma=0.05, seed=0):
    """Two robots in one field (the square layout: the same four anchors whatever the seed),
    each with its stated start, and ranges between them from their truth."""
    from rosam.core.trajectory import Trajectory

    cfg = Config()
    srcs = {r: open_source(f"sim:default?seed={i + 1}&duration_s={duration_s}", cfg) for i, r in enumerate("AB")}
    assert srcs["A"].meta.ground_truth.anchors == srcs["B"].meta.ground_truth.anchors
    events = list(heapq.merge(*(_named(s, r) for r, s in srcs.items()), key=lambda e: e.t))
    ga, gb = (srcs[r].meta.ground_truth.trajectory for r in "AB")
    rng = np.random.default_rng(seed)
    for t in np.linspace(max(ga.t[0], gb.t[0]) + 1, min(ga.t[-1], gb.t[-1]) - 1, n_robot_ranges):
        d = float(np.linalg.norm(ga.positions_at([t])[0] - gb.positions_at([t])[0]))
        events.append(RobotRangeEvent(float(t), "A", "B", abs(d + rng.normal(0, robot_sigma))))
    events.sort(key=lambda e: e.t)
    gt = GroundTruth(Trajectory.empty(), dict(srcs["A"].meta.ground_truth.anchors), robots={"A": ga, "B": gb})
    meta = SourceMeta("shared", start_pose=srcs["A"].meta.start_pose, ground_truth=gt, robots=["A", "B"],
                      start_poses={r: s.meta.start_pose for r, s in srcs.items()})
    return Source(meta, events), srcs


def test_the_smoother_estimates_robots_jointly_and_each_no_worse_than_alone():
    from rosam.smoother.joint import JointSmoother

    src, alone_src = shared_field()
    res = run_pipeline(src, ["rosam"], Config(), refine=True, progress=False)
    run = res.result.runs["rosam"]
    assert isinstance(run.estimator, JointSmoother)
    m = res.metrics["estimators"]["rosam"]
    assert m["stats"]["inter_robot_ranges_used"] >= 100
    assert not m["stats"].get("internal_errors")
    assert m["ranges_used"] == sum(m["robots"][r]["ranges_used"] for r in "AB")
    per = []
    for r, s in alone_src.items():
        alone = run_pipeline(s, ["rosam"], Config(), refine=True, progress=False).metrics["estimators"]["rosam"]
        mine = m["robots"][r]
        assert mine["inter_robot_ranges_used"] >= 100
        assert mine["ate_final_m"] <= alone["ate_final_m"] + 1e-3, (r, mine, alone)
        assert mine["ate_online_m"] <= alone["ate_online_m"] * 1.05 + 1e-3, (r, mine, alone)
        per.append(mine["ate_final_m"])
    assert m["ate_final_m"] <= 1.2 * np.mean(per)
    assert len(run.robots["B"].final) > 0 and len(run.robots["B"].refined) > 0
    # each robot's final trajectory is the one before the refine, as one robot's is
    np.testing.assert_array_equal(run.robots[run.lead].final.poses, run.final.poses)
    assert not np.array_equal(run.robots["B"].final.poses, run.robots["B"].refined.poses)


def test_robot_ranges_before_a_robot_is_in_the_window_are_counted_not_fatal():
    from rosam.smoother.joint import JointSmoother
    from rosam.core.source import EstimatorContext

    src, _ = shared_field(duration_s=15, n_robot_ranges=30)
    events = list(src) + [RobotRangeEvent(5.0, "A", "ghost", 3.0)]
    events.sort(key=lambda e: e.t)
    j = JointSmoother(Config().rosam, EstimatorContext.from_meta(src.meta), ["A", "B"])
    for ev in events:
        j.process(ev)
    j.finish()
    assert j.stats.extra["inter_robot_ranges_waiting"] >= 1 and not j.stats.extra.get("internal_errors")
    assert j.robots() == ["A", "B"] or j.robots() == ["B", "A"]
    for r in "AB":
        est = j.estimate_of(r)
        assert est is not None and np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.cov))


def test_the_report_shows_every_robot(tmp_path):
    from rosam.pipeline import compare

    src, _ = shared_field(duration_s=20, n_robot_ranges=40)
    res = compare(src, ["rosam", "deadreckoning"], Config(), tmp_path / "cmp", refine=False, progress=False, rrd=False)
    md = (tmp_path / "cmp" / "report.md").read_text()
    assert "## Robots" in md
    for name in ("rosam", "deadreckoning"):
        for r in "AB":
            assert f"| {name} | {r} |" in md
    assert (tmp_path / "cmp" / "report.png").stat().st_size > 10_000
    views = __import__("rosam.report.geometry", fromlist=["x"]).estimator_views(res.result)
    assert all(set(v.robot_paths) == {"A", "B"} for v in views)


def test_left_out_robot_ranges_and_robots_are_warned():
    src, _ = shared_field(duration_s=15, n_robot_ranges=20)
    events = list(src) + [RobotRangeEvent(7.0, "A", "ghost", 3.0)]
    events.sort(key=lambda e: e.t)
    src = Source(src.meta, events)
    res = run_pipeline(src, ["rosam", "ekf"], Config(), refine=False, progress=False)
    w = " | ".join(res.metrics["warnings"])
    for name in ("rosam", "ekf"):
        assert f"{name}: 1 robot-to-robot range(s) came while one of their robots was not in the estimate" in w
    unnamed = Source(dataclasses.replace(src.meta, robots=[]), events)  # robots not named: one EKF per robot
    w = " | ".join(run_pipeline(unnamed, ["ekf"], Config(), refine=False, progress=False).metrics["warnings"])
    assert "ekf estimates each robot alone: 21 robot-to-robot range(s) were not used" in w


def test_a_robot_without_a_start_is_placed_from_the_mapped_anchors():
    """sim:multirobot states robot A's start only: B is placed in A's frame from its ranges to
    the anchors the window has mapped (a fix, then its heading from its own path), later
    than it appears; its estimate is then in the frame of A's."""
    res = run_pipeline("sim:multirobot?seed=1&n_robots=2&duration_s=80", ["rosam"], Config(), refine=False,
                       progress=False)
    m = res.metrics["estimators"]["rosam"]
    run = res.result.runs["rosam"]
    assert run.estimator.stats_of("B").extra["placed_after_s"] > 0
    assert m["robots"]["B"]["ate_final_m"] < 0.1 and m["robots"]["A"]["ate_final_m"] < 0.1
    # one alignment for both: B is placed where A's map says, not in a frame of its own
    assert m["ate_final_m"] < 1.5 * max(m["robots"]["A"]["ate_final_m"], m["robots"]["B"]["ate_final_m"])
    assert m["robots"]["B"]["inter_robot_ranges_used"] > 0
