"""The seeded simulator: well-formed streams, exact replay, options, and the statistics each
scenario promises (noise level, NLOS rate, dropouts, rates)."""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from rosam.config import Config
from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent, event_key
from rosam.sources import open_source
from rosam.sources.sim import SCENARIOS, list_scenarios, open_sim
from rosam.sources.sim_config import SimConfig

SHORT = {"duration_s": "30"}


def split(events):
    odom = [e for e in events if isinstance(e, OdometryEvent)]
    ranges = [e for e in events if isinstance(e, RangeEvent)]
    return odom, ranges


def range_errors(src, ranges):
    """measured - true range, with truth interpolated at the range stamps."""
    gt = src.meta.ground_truth
    t = np.array([r.t for r in ranges])
    pos = gt.trajectory.positions_at(t)
    anchors = np.array([gt.anchors[r.anchor] for r in ranges])
    true = np.hypot(*(pos - anchors).T)
    return np.array([r.range for r in ranges]) - true


@pytest.mark.parametrize("name", sorted(set(SCENARIOS) - {"long"}))
def test_every_scenario_is_well_formed_and_time_ordered(name):
    src = open_sim(name, SHORT, Config())
    events = list(src)
    assert src.meta.name == f"sim:{name}?duration_s=30"
    ts = [e.t for e in events]
    assert all(a <= b for a, b in zip(ts, ts[1:]))
    assert ts[0] >= 0.0 and ts[-1] <= 30.0
    ids = set(src.meta.ground_truth.anchors)
    robots = set(src.meta.robots) or {None}  # several robots: every event names one of them
    for e in events:
        assert math.isfinite(e.t)
        if isinstance(e, RobotRangeEvent):
            assert {e.robot, e.other} <= robots and e.robot != e.other and math.isfinite(e.range)
        elif isinstance(e, RangeEvent):
            # noise may take a range next to an anchor below zero, as a device does (the stream
            # guard drops those); never by more than the noise's 6 sigma
            assert e.anchor in ids and math.isfinite(e.range) and e.range >= -6.0 * Config().sim.range_sigma
            assert e.robot in robots
        else:
            assert math.isfinite(e.distance) and math.isfinite(e.dheading) and e.robot in robots
    if src.cfg.start_pose_known:
        assert src.meta.start_pose == tuple(src.meta.ground_truth.trajectory.poses[0])
    else:  # a scenario without one (sim:room) starts as a live run does
        assert src.meta.start_pose is None


def test_default_scenario_is_the_seeds_setup():
    src = open_source("sim", Config())
    assert src.meta.name == "sim:default"
    assert src.meta.ground_truth.anchors == {"0": (0.0, 0.0), "1": (5.0, 0.0), "2": (0.0, 5.0), "3": (5.0, 5.0)}
    odom, ranges = split(list(src))
    duration = 120.0
    assert len(odom) == pytest.approx(10 * duration, abs=2)
    for a in "0123":
        assert sum(r.anchor == a for r in ranges) == pytest.approx(20 * duration, abs=2)
    err = range_errors(src, ranges)
    assert abs(err.mean()) < 0.01 and err.std() == pytest.approx(0.08, rel=0.05)
    # the run ends where it started (loop closure applies) and the path excites every anchor
    traj = src.meta.ground_truth.trajectory
    assert np.hypot(*(traj.xy[-1] - traj.xy[0])) < 0.05
    for ax, ay in src.meta.ground_truth.anchors.values():
        assert np.hypot(traj.xy[:, 0] - ax, traj.xy[:, 1] - ay).min() < 1.5


def test_odometry_integrates_to_the_truth_and_noise_is_realistic():
    from rosam.core.se2 import integrate

    noiseless = {k: 0 for k in ("odom_dist_noise", "odom_dist_floor", "odom_heading_noise",
                                "odom_heading_per_m", "odom_heading_floor")}
    for options, lo, hi in ((noiseless, 0.0, 0.01), ({}, 0.02, 2.0)):
        src = open_sim(None, {k: str(v) for k, v in options.items()}, Config())
        pose = np.array(src.meta.start_pose)
        for e in src:
            if isinstance(e, OdometryEvent):
                pose = integrate(pose, e)
        end = src.meta.ground_truth.trajectory.xy[-1]
        assert lo <= np.hypot(*(pose[:2] - end)) <= hi


def test_same_seed_same_events_and_replay_is_exact():
    a = open_sim("nlos", {"time_jitter_s": "0.01", "burst_rate": "0.05", **SHORT}, Config())
    b = open_sim("nlos", {"time_jitter_s": "0.01", "burst_rate": "0.05", **SHORT}, Config())
    first = list(a)
    assert first == list(a) == list(b)
    c = open_sim("nlos", {"seed": "1", **SHORT}, Config())
    assert list(c) != first


def test_config_section_is_the_base_and_options_override_the_scenario():
    cfg = Config()
    cfg.sim = SimConfig(seed=5, range_sigma=0.2, scenario="bias")
    src = open_source("sim", cfg)
    s = src.meta.extra["settings"]
    assert src.meta.name == "sim:bias" and s["seed"] == 5 and s["range_sigma"] == 0.2 and s["range_scale"] == 1.05
    src = open_source("sim:bias?range_scale=1.1&n_anchors=16&layout=grid&odometry=false", cfg)
    s = src.meta.extra["settings"]
    assert s["range_scale"] == 1.1 and s["n_anchors"] == 16 and s["odometry"] is False
    assert len(src.meta.ground_truth.anchors) == 16


@pytest.mark.parametrize("spec, words", [
    ("sim?nosuch=1", "unknown sim option 'nosuch'"),
    ("sim?n_anchors=many", "must be an integer"),
    ("sim?range_sigma=abc", "must be a number"),
    ("sim?odometry=maybe", "true or false"),
    ("sim?layout=hexagon", "layout must be one of"),
    ("sim?trajectory=spiral", "trajectory must be one of"),
    ("sim?dropout=1.5", "dropout"),
    ("sim?duration_s=-1", "duration_s"),
    ("sim?range_sigma=nan", "finite"),
    ("sim:nosuch", "unknown sim scenario 'nosuch'"),
    ("sim?scenario=nlos", "sim:NAME"),
])
def test_bad_option_is_a_clear_source_error(spec, words):
    with pytest.raises(SourceError, match=words.replace("(", r"\(")):
        open_source(spec, Config())


def test_nlos_outliers_are_positive_at_the_set_rate():
    src = open_sim("nlos", {"duration_s": "60"}, Config())
    _, ranges = split(list(src))
    err = range_errors(src, ranges)
    outliers = err > 0.5  # 6 sigma of the Gaussian noise; NLOS bias is at least 1 m
    assert outliers.mean() == pytest.approx(0.05, abs=0.01)
    assert err[outliers].min() > 0.6 and err[outliers].max() < 5.0 + 0.5
    assert (err < -0.5).sum() == 0


def test_range_scale_and_offset_are_applied():
    src = open_sim("bias", SHORT, Config())
    _, ranges = split(list(src))
    gt = src.meta.ground_truth
    t = np.array([r.t for r in ranges])
    true = np.hypot(*(gt.trajectory.positions_at(t) - np.array([gt.anchors[r.anchor] for r in ranges])).T)
    scale, offset = np.polyfit(true, [r.range for r in ranges], 1)
    assert scale == pytest.approx(1.05, abs=0.01) and offset == pytest.approx(0.3, abs=0.03)


def test_dropouts_reduce_the_range_count():
    full = split(list(open_sim(None, SHORT, Config())))[1]
    some = split(list(open_sim(None, {"dropout": "0.3", **SHORT}, Config())))[1]
    assert len(some) / len(full) == pytest.approx(0.7, abs=0.03)
    bursts = split(list(open_sim(None, {"burst_rate": "0.1", "burst_s": "2", **SHORT}, Config())))[1]
    assert len(bursts) < 0.95 * len(full)
    # an outage silences one anchor for a while: some gap far longer than the 0.05 s period
    gaps = max(np.diff([r.t for r in bursts if r.anchor == a]).max() for a in "0123")
    assert gaps > 0.5


def test_time_jitter_keeps_time_order():
    events = list(open_sim(None, {"time_jitter_s": "0.2", "duration_s": "150"}, Config()))
    ts = [e.t for e in events]
    assert all(a <= b for a, b in zip(ts, ts[1:]))
    assert len(split(events)[1]) == 150 * 80


def test_noodom_has_no_odometry():
    odom, ranges = split(list(open_sim("noodom", SHORT, Config())))
    assert not odom and ranges


def test_known_anchors_are_in_meta_perturbed_by_sigma():
    src = open_sim("known", SHORT, Config())
    known = src.meta.known_anchors
    assert [k.id for k in known] == ["0", "1", "2", "3"] and all(k.sigma == 0.1 for k in known)
    err = [math.hypot(k.x - src.meta.ground_truth.anchors[k.id][0], k.y - src.meta.ground_truth.anchors[k.id][1])
           for k in known]
    assert 0 < max(err) < 0.5
    assert open_sim("default", SHORT, Config()).meta.known_anchors == []


@pytest.mark.parametrize("n, layout", [(16, "grid"), (64, "grid"), (9, "random"), (8, "square")])
def test_many_anchors(n, layout):
    src = open_sim(None, {"n_anchors": str(n), "layout": layout, "field_size": "20", "duration_s": "5"}, Config())
    assert len(src.meta.ground_truth.anchors) == n
    _, ranges = split(list(src))
    assert {r.anchor for r in ranges} == {str(i) for i in range(n)}
    assert len(set(src.meta.ground_truth.anchors.values())) == n


def test_rates_follow_the_options():
    odom, ranges = split(list(open_sim(None, {"odom_rate": "50", "range_rate": "5", **SHORT}, Config())))
    assert len(odom) == 50 * 30 + 1 and len(ranges) == 5 * 4 * 30


def test_long_streams_lazily():
    src = open_source("sim:long", Config())
    assert src.meta.extra["settings"]["duration_s"] == 19330.0
    assert len(src.meta.ground_truth.trajectory) == 193301
    first = list(itertools.islice(iter(src), 1000))
    assert len(first) == 1000 and first[-1].t < 120.0
    assert not isinstance(src._generate(), list)


def test_list_scenarios_has_a_line_for_each():
    scenarios = list_scenarios()
    assert {"default", "nlos", "dropouts", "bias", "noodom", "loop", "lawnmower", "random", "known", "long"} <= set(scenarios)
    assert all(desc and "\n" not in desc for desc in scenarios.values())


@pytest.mark.parametrize("family", ["s", "zigzag", "loop", "lawnmower", "random"])
def test_paths_are_drivable_and_closed(family):
    """A differential-drive robot: forward only, continuous heading, turn rate within the
    limit (plus the at most 25 % lap adjustment), back at the start after whole laps."""
    src = open_sim(None, {"trajectory": family, "field_size": "20", "speed": "1", "max_turn_rate": "0.8",
                          "duration_s": "600"}, Config())
    traj = src.meta.ground_truth.trajectory
    dt = np.diff(traj.t)
    w = np.abs(np.diff(np.unwrap(traj.poses[:, 2]))) / dt
    v = np.hypot(*np.diff(traj.xy, axis=0).T) / dt
    assert w.max() <= 0.8 * 1.25 * 1.05 and v.max() <= 1.0 * 1.25 * 1.01 and v.min() > 0.0
    assert src.meta.extra["laps"] == pytest.approx(round(src.meta.extra["laps"]))
    assert np.hypot(*(traj.xy[-1] - traj.xy[0])) < 0.05


# The first 2000 events of seeded streams as the simulator gave them before lateral slip,
# holonomic platforms, stated sigmas, heavy tails and stated odometry covariances existed
# (tests/data/pinned_sim_streams.npz: t, kind, anchor, value columns): with all of those off
# the streams must not change. Compared to 1e-12, not by a hash of their text: numpy's
# vectorised sin, cos and hypot may differ in the last bit between releases (2.4 did).
PINNED_STREAMS = [
    ("default", {}),
    ("nlos", {"seed": "3", "time_jitter_s": "0.01", "burst_rate": "0.05"}),
    ("random", {"duration_s": "60"}),
    ("known", {"odom_scale": "1.02"}),
]


@pytest.mark.parametrize("name, options", PINNED_STREAMS)
def test_existing_streams_are_unchanged(name, options):
    from pathlib import Path

    pinned = np.load(Path(__file__).parent / "data" / "pinned_sim_streams.npz")[name]
    rows = []
    for ev in open_sim(name, options, Config()):
        if len(rows) == len(pinned):
            break
        if isinstance(ev, RangeEvent):
            assert ev.sigma is None
            rows.append((ev.t, 1.0, float(ev.anchor), ev.range, 0.0, 0.0))
        else:
            assert ev.cov is None
            rows.append((ev.t, 0.0, -1.0, ev.dx, ev.dy, ev.dtheta))
    np.testing.assert_allclose(np.array(rows), pinned, rtol=1e-12, atol=1e-12)


NOISELESS = {k: "0" for k in ("odom_dist_noise", "odom_dist_floor", "odom_heading_noise",
                              "odom_heading_per_m", "odom_heading_floor")}


def _dead_reckoned_error(src, keep_dy=True):
    """Largest distance between dead reckoning and the truth along the whole run."""
    from rosam.core.se2 import integrate

    gt = src.meta.ground_truth.trajectory
    pose, worst = np.array(src.meta.start_pose), 0.0
    for e in src:
        if isinstance(e, OdometryEvent):
            pose = integrate(pose, e if keep_dy else OdometryEvent(e.t, e.dx, 0.0, e.dtheta))
            worst = max(worst, float(np.hypot(*(pose[:2] - gt.positions_at([e.t])[0]))))
    return worst


@pytest.mark.parametrize("name", ["slip", "crab"])
def test_sideways_motion_integrates_exactly_to_the_truth(name):
    src = open_sim(name, NOISELESS, Config())
    assert _dead_reckoned_error(src) < 1e-6
    assert _dead_reckoned_error(src, keep_dy=False) > 3.0  # without dy: the lateral part is real motion


def test_lateral_slip_is_a_fraction_of_forward_motion_and_noisy():
    odom, _ = split(list(open_sim("slip", SHORT, Config())))
    moving = [e for e in odom if e.dx > 0.01]
    ratio = np.median([e.dy / e.dx for e in moving])
    assert ratio == pytest.approx(0.2, abs=0.01)
    assert np.std([e.dy / e.dx for e in moving]) > 0.005  # dy has its own noise
    assert all(e.cov is None for e in odom)


def test_holonomic_keeps_its_heading_and_crabs():
    src = open_sim("crab", SHORT, Config())
    th = src.meta.ground_truth.trajectory.poses[:, 2]
    assert np.ptp(th) < 1e-12
    odom, _ = split(list(src))
    assert max(abs(e.dtheta) for e in odom) < 0.05  # heading noise only
    assert sum(abs(e.dy) for e in odom) > 0.3 * sum(math.hypot(e.dx, e.dy) for e in odom)
    assert min(e.dx for e in odom) < -0.01  # it drives backwards too


@pytest.mark.parametrize("spec, words", [("holonomic=true&lateral_slip=0.1", "holonomic"),
                                          ("lateral_slip=3", "lateral_slip")])
def test_bad_platform_options(spec, words):
    from urllib.parse import parse_qsl

    with pytest.raises(SourceError, match=words):
        open_sim(None, dict(parse_qsl(spec)), Config())


def test_new_regression_scenarios_say_what_they_promise():
    one = open_sim("oneanchor", SHORT, Config())
    assert list(one.meta.ground_truth.anchors.values()) == [(5.0, 5.0)]
    sparse = open_sim("sparse", {}, Config())
    _, ranges = split(list(sparse))
    assert len(ranges) == pytest.approx(4 * 60, abs=25) and len(sparse.meta.known_anchors) == 4
    ro = open_sim("rangeonly", SHORT, Config())
    odom, ranges = split(list(ro))
    assert not odom and len(ro.meta.known_anchors) == 4
    gt = ro.meta.ground_truth.trajectory
    speed = np.hypot(*np.diff(gt.xy, axis=0).T) / np.diff(gt.t)
    assert np.median(speed) == pytest.approx(1.0, rel=0.1)


def test_a_rectangular_field_and_the_dwm1001_stand_in():
    src = open_sim("dwm1001", {}, Config())
    gt = src.meta.ground_truth
    assert sorted(gt.anchors.values()) == [(0.0, 0.0), (0.0, 9.0), (12.0, 0.0), (12.0, 9.0)]
    odom, ranges = split(list(src))
    assert not odom and len(src.meta.known_anchors) == 4
    xy = gt.trajectory.xy  # the tag walks inside the room, across most of it
    assert xy.min() >= -0.01 and xy[:, 0].max() <= 12.01 and xy[:, 1].max() <= 9.01
    assert np.ptp(xy[:, 0]) > 10.0 and np.ptp(xy[:, 1]) > 7.0
    speed = np.hypot(*np.diff(xy, axis=0).T) / np.diff(gt.trajectory.t)
    assert np.median(speed) == pytest.approx(0.8, rel=0.05)
    assert len(ranges) / src.cfg.duration_s == pytest.approx(40.0, rel=0.01)  # 4 anchors x 10 Hz
    # field_size_y = field_size is the square field, event for event
    a = list(open_sim("loop", {"duration_s": "5"}, Config()))
    b = list(open_sim("loop", {"duration_s": "5", "field_size_y": "20"}, Config()))
    assert a == b


# -- several robots and tags (issue 23)

def _keys(events):
    return [event_key(e) for e in events]


def test_multirobot_shape_per_robot_truth_and_starts():
    src = open_source("sim:multirobot", Config())
    evs = list(src)
    meta, cfg = src.meta, src.cfg
    assert meta.robots == ["A", "B", "C"] and set(meta.ground_truth.robots) == {"A", "B", "C"}
    n_truth = int(cfg.duration_s * cfg.odom_rate) + 1
    assert all(len(t) == n_truth for t in meta.ground_truth.robots.values())
    assert meta.ground_truth.trajectory is meta.ground_truth.robots["A"]
    # robot A's start is stated; the others must be placed from ranges
    assert meta.start_poses == {"A": tuple(meta.ground_truth.robots["A"].poses[0])} == {"A": meta.start_pose}
    starts = np.array([t.xy[0] for t in meta.ground_truth.robots.values()])
    assert min(np.hypot(*(starts[i] - starts[j])) for i in range(3) for j in range(i)) > 1.0
    for r in "ABC":
        mine = [e for e in evs if not isinstance(e, RobotRangeEvent) and e.robot == r]
        assert sum(isinstance(e, OdometryEvent) for e in mine) == n_truth
        assert sum(isinstance(e, RangeEvent) for e in mine) == cfg.duration_s * cfg.range_rate * cfg.n_anchors
    between = [e for e in evs if isinstance(e, RobotRangeEvent)]
    pairs = {(e.robot, e.other) for e in between}
    assert pairs == {("A", "B"), ("A", "C"), ("B", "C")}
    # 2 Hz for each pair, less those beyond inter_robot_max_range (12 m)
    assert 0.8 * 3 * 2.0 * 180 < len(between) < 3 * 2.0 * 180
    gt = meta.ground_truth.robots
    err = [e.range - np.hypot(*(gt[e.robot].positions_at([e.t])[0] - gt[e.other].positions_at([e.t])[0]))
           for e in between]
    assert np.std(err) == pytest.approx(cfg.range_sigma, rel=0.15) and abs(np.mean(err)) < 0.02
    far = [np.hypot(*(gt["A"].positions_at([t])[0] - gt["B"].positions_at([t])[0])) for t in np.arange(0, 180, 0.5)]
    assert max(far) > 12.0  # the limit bites: the missing ranges are the far ones


def test_multirobot_is_seeded_and_robots_are_independent():
    a, b = list(open_source("sim:multirobot?duration_s=20", Config())), list(open_source("sim:multirobot?duration_s=20", Config()))
    assert _keys(a) == _keys(b)
    other = list(open_source("sim:multirobot?duration_s=20&seed=1", Config()))
    assert _keys(other) != _keys(a)
    # robot A is the one-robot run of the seed; adding robots leaves robots A and B as they were
    one = list(open_source("sim:default?duration_s=20", Config()))
    two = list(open_source("sim:default?duration_s=20&n_robots=2", Config()))
    three = list(open_source("sim:default?duration_s=20&n_robots=3&inter_robot_rate=1", Config()))
    strip = lambda evs, r: [dataclasses.replace(e, robot=None) for e in evs  # noqa: E731
                            if not isinstance(e, RobotRangeEvent) and e.robot == r]
    assert _keys(strip(two, "A")) == _keys(one) and _keys(strip(three, "B")) == _keys(strip(two, "B"))


@pytest.mark.parametrize("spec, robot", [("sim:multirobot?duration_s=30", "B"), ("sim:multirobot?duration_s=30", "A"),
                                         ("sim:tags?duration_s=30", "D")])
def test_robot_option_keeps_one_robot_as_a_one_robot_stream(spec, robot):
    joint = open_source(spec, Config())
    one = open_source(f"{spec}&robot={robot}", Config())
    evs = list(one)
    assert all(e.robot is None for e in evs) and not any(isinstance(e, RobotRangeEvent) for e in evs)
    assert one.meta.robots == [] and one.meta.start_poses == {} and one.meta.ground_truth.robots == {}
    assert one.meta.name == f"{spec}&robot={robot}"
    mine = [dataclasses.replace(e, robot=None) for e in joint if not isinstance(e, RobotRangeEvent) and e.robot == robot]
    assert _keys(evs) == _keys(mine)  # the very data the joint run has for that robot
    truth = joint.meta.ground_truth.robots[robot]
    assert np.array_equal(one.meta.ground_truth.trajectory.poses, truth.poses)
    assert one.meta.start_pose == joint.meta.start_poses.get(robot)
    assert [(k.id, k.x, k.y) for k in one.meta.known_anchors] == [(k.id, k.x, k.y) for k in joint.meta.known_anchors]


def test_tags_are_ranges_only_against_known_anchors():
    src = open_source("sim:tags", Config())
    evs = list(src)
    assert src.meta.robots == ["A", "B", "C", "D"] and all(isinstance(e, RangeEvent) for e in evs)
    assert len(src.meta.known_anchors) == 4 and set(src.meta.start_poses) == {"A", "B", "C", "D"}
    for r, traj in src.meta.ground_truth.robots.items():
        rs = [e for e in evs if e.robot == r]
        assert len(rs) == 116 * 10 * 4
        assert src.meta.start_poses[r] == tuple(traj.poses[0])
        assert (traj.xy >= -1e-9).all() and (traj.xy <= [12 + 1e-9, 9 + 1e-9]).all()  # inside the room
    assert _keys(evs) == _keys(open_source("sim:tags", Config()))
    assert len(list(open_source("sim:tags?n_tags=2&duration_s=10", Config()))) == 2 * 10 * 10 * 4


@pytest.mark.parametrize("options, message", [
    ({"n_robots": "0"}, "n_robots"), ({"n_tags": "x"}, "n_tags"), ({"n_robots": "101"}, "n_robots"),
    ({"inter_robot_rate": "-1"}, "inter_robot_rate"), ({"inter_robot_max_range": "nan"}, "inter_robot_max_range"),
    ({"robot": "Z"}, "no such robot"), ({"n_robot": "2"}, "unknown sim option"),
    ({"duration_s": "1e6", "n_robots": "20"}, "max_events")])
def test_multi_robot_options_are_checked(options, message):
    with pytest.raises(SourceError, match=message):
        open_sim("multirobot", options, Config())
