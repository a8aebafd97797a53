"""PyFG in (pyfg: source) and out (rosam export --format pyfg): the GOATS files from the gtsam
wheel, hand-written files for every rule of the format, and a round trip that keeps every event."""
import dataclasses
import io
import math

import numpy as np
import pytest

from rosam.cli import main as cli_main
from rosam.config import load_config
from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent, event_key
from rosam.core.se2 import integrate
from rosam.metrics import ate
from rosam.sources import open_source
from rosam.sources.pyfg import upper_to_matrix
from rosam.sources.pyfg_write import landmark_names, model_covariance, write_pyfg

CFG = load_config()


def _open(tmp_path, text, opts=""):
    p = tmp_path / "g.pyfg"
    p.write_text(text)
    return open_source(f"pyfg:{p}{opts}", CFG)


def _dead_reckon(src):
    pose = np.array(src.meta.start_pose or (0.0, 0.0, 0.0))
    out = [pose]
    for ev in src:
        if isinstance(ev, OdometryEvent):
            pose = integrate(pose, ev)
            out.append(pose)
    return np.array(out)


@pytest.mark.parametrize("name, n_odom, n_range, n_anchors", [("goats_15", 472, 786, 3), ("goats_16", 200, 572, 4)])
def test_goats_from_the_wheel(name, n_odom, n_range, n_anchors):
    src = open_source(f"pyfg:{name}", CFG)
    evs = list(src)
    odo = [e for e in evs if isinstance(e, OdometryEvent)]
    rng = [e for e in evs if isinstance(e, RangeEvent)]
    assert (len(odo), len(rng)) == (n_odom, n_range)
    assert all(a.t <= b.t for a, b in zip(evs, evs[1:]))
    assert len(src.meta.ground_truth.anchors) == n_anchors and not src.meta.known_anchors
    assert src.meta.start_pose is None  # no pose prior: the first VERTEX_SE2 is truth only
    assert not src.problems
    # the vehicle moves along body y: most of the odometry's length is dy
    assert sum(abs(e.dy) for e in odo) > 0.9 * sum(math.hypot(e.dx, e.dy) for e in odo)
    # variance, not sigma: 0.5625 m^2 is 0.75 m
    assert rng[0].sigma == pytest.approx(0.75)
    assert odo[0].cov_matrix()[0, 0] == pytest.approx(4e-4) and odo[0].cov_matrix()[2, 2] == pytest.approx(4e-6)
    # unstamped poses: pose k at k seconds, each range at its pose's time
    assert [e.t for e in odo[:3]] == [1.0, 2.0, 3.0]
    # these files' VERTEX_SE2 poses are their own odometry chain: dead reckoning matches them exactly
    from rosam.core.trajectory import Trajectory
    dr = _dead_reckon(src)
    gt = src.meta.ground_truth
    err, _ = ate(Trajectory(gt.trajectory.t, dr), gt)
    assert err < 1e-6


GRAPH = """VERTEX_XY L0 10.0 0.0
VERTEX_XY L7 0.0 10.0
VERTEX_XY:PRIOR 0.0 L7 0.1 9.9 0.04 0.0 0.04
VERTEX_SE2 1700000001000000000 A0 0.0 0.0 0.0
VERTEX_SE2 1700000002000000000 A1 1.0 0.0 0.0
VERTEX_SE2 1700000003000000000 A2 1.0 1.0 1.5707963
VERTEX_SE2:PRIOR 1700000001000000000 A0 0.0 0.0 0.0 1e-4 0 0 1e-4 0 1e-6
VERTEX_SE2 1700000001000000000 B0 5.0 5.0 0.0
VERTEX_SE2 1700000002000000000 B1 5.0 6.0 0.0
EDGE_SE2 1700000002000000000 A0 A1 1.0 0.0 0.0 0.01 0.001 0.002 0.02 0.003 0.03
EDGE_SE2 1700000003000000000 A1 A2 0.0 1.0 1.5707963 0.01 0 0 0.01 0 0.01
EDGE_SE2 1700000003000000000 A0 A2 0.0 1.0 1.5707963 0.01 0 0 0.01 0 0.01
EDGE_SE2 1700000002000000000 B0 B1 0.0 1.0 0.0 0.01 0 0 0.01 0 0.01
EDGE_RANGE 0 A1 L0 9.0 0.25
EDGE_RANGE 1700000002500000000 L7 A1 9.5 0.01
EDGE_RANGE 1700000002000000000 A1 B1 6.4 0.01
EDGE_RANGE 1700000002000000000 B1 L0 7.0 0.01
EDGE_RANGE 1700000002000000000 A2 L0 oops 0.01
EDGE_RANGE 1700000002000000000 A2 L0
"""


def test_rules_of_the_format(tmp_path):
    src = _open(tmp_path, GRAPH, "?robot=A")
    evs = list(src)
    assert [type(e).__name__[0] for e in evs] == ["O", "R", "R", "O"]
    o1, r0, r7, o2 = evs
    assert (o1.t, r0.t, r7.t, o2.t) == pytest.approx((1.7e9 + 2, 1.7e9 + 2, 1.7e9 + 2.5, 1.7e9 + 3), abs=1e-6)
    assert r0.t == o1.t  # nanoseconds; a 0 stamp takes its pose's time
    assert (r0.anchor, r0.sigma, r7.anchor, r7.sigma) == ("0", 0.5, "7", pytest.approx(0.1))
    # upper triangle, row by row: c00 c01 c02 c11 c12 c22
    assert o1.cov == ((0.01, 0.001, 0.002), (0.001, 0.02, 0.003), (0.002, 0.003, 0.03))
    assert (o2.dx, o2.dy) == (0.0, 1.0)
    assert src.meta.start_pose == (0.0, 0.0, 0.0)
    (k,) = src.meta.known_anchors
    assert (k.id, k.x, k.y, k.sigma) == ("7", 0.1, 9.9, pytest.approx(0.2))
    assert src.meta.ground_truth.anchors == {"0": (10.0, 0.0), "7": (0.0, 10.0)}
    assert list(src.meta.ground_truth.trajectory.t) == pytest.approx([1.7e9 + 1, 1.7e9 + 2, 1.7e9 + 3], abs=1e-6)
    c = src.problems.counts
    assert c["malformed line"] == 2 and src.problems.fatal
    assert c["unused range to another robot"] == 1
    assert c["unused relative pose (loop closure or inter-robot)"] == 1
    assert any(":18:" in m for m in src.problems.messages)  # file:line
    again = list(src)
    assert again == evs and src.problems.counts == c  # a second pass counts afresh, not twice


def test_robot_option_picks_another_robot(tmp_path):
    src = _open(tmp_path, GRAPH, "?robot=B")
    evs = list(src)
    assert [type(e).__name__[0] for e in evs] == ["O", "R"]
    assert evs[1].anchor == "0" and src.meta.start_pose is None
    assert src.meta.extra["robots"] == ["A", "B"]
    with pytest.raises(SourceError, match="no robot 'C'"):
        _open(tmp_path, GRAPH, "?robot=C")


def test_relative_landmark_edges_are_counted_unused(tmp_path):
    src = _open(tmp_path, "VERTEX_SE2 0 A0 0 0 0\nEDGE_SE2_XY 0 A0 L0 1 2 1 0 1\n")
    assert list(src) == [] and src.problems.counts["unused EDGE_SE2_XY"] == 1 and not src.problems.fatal


def test_unstamped_poses_use_dt(tmp_path):
    text = "VERTEX_SE2 0 A0 0 0 0\nVERTEX_SE2 0 A1 1 0 0\nEDGE_SE2 0 A0 A1 1 0 0 1 0 0 1 0 1\nEDGE_RANGE 0 A1 L0 3 1\n"
    evs = list(_open(tmp_path, text, "?dt=0.5"))
    assert [e.t for e in evs] == [0.5, 0.5]


@pytest.mark.parametrize("line", ["VERTEX_SE3:QUAT 0 A0 0 0 0 0 0 0 1", "VERTEX_XYZ L0 1 2 3",
                                  "EDGE_SE3:QUAT 0 A0 A1 0 0 0 0 0 0 1"])
def test_three_d_files_are_a_clear_error(tmp_path, line):
    with pytest.raises(SourceError, match="3-D"):
        _open(tmp_path, line + "\n")


def test_three_d_file_exits_2(tmp_path, capsys):
    p = tmp_path / "g3.pyfg"
    p.write_text("VERTEX_SE3:QUAT 0 A0 0 0 0 0 0 0 1\n")
    assert cli_main(["run", f"pyfg:{p}", "-e", "deadreckoning", "--out", str(tmp_path / "o")]) == 2
    assert "3-D" in capsys.readouterr().err


@pytest.mark.parametrize("spec", ["pyfg:/no/such.pyfg", "pyfg:nosuch_shipped", "pyfg:goats_15?bogus=1",
                                  "pyfg:goats_15?dt=-1"])
def test_bad_spec_is_a_source_error(spec):
    with pytest.raises(SourceError):
        open_source(spec, CFG)


def test_garbage_never_raises(tmp_path):
    data = bytes(range(256)) * 3 + b"\nEDGE_SE2 1 A0\nVERTEX_SE2 x A0 1 2 3\nEDGE_RANGE 1 A0 L0 nan 1\n"
    p = tmp_path / "junk.pyfg"
    p.write_bytes(data + b"VERTEX_SE2 0 A0 0 0 0\n")
    src = open_source(f"pyfg:{p}", CFG)
    assert list(src) == [] and src.problems.counts["malformed line"] >= 3


def test_upper_triangle_and_landmark_names():
    assert upper_to_matrix([1, 2, 3]) == ((1.0, 2.0), (2.0, 3.0))
    assert landmark_names(["3", "0CA8", "0", "x"]) == {"3": "L3", "0CA8": "L1", "0": "L0", "x": "L2"}


def _events(spec):
    src = open_source(spec, CFG)
    return src, list(src)


@pytest.mark.parametrize("spec", ["sim:known?duration_s=20", "pyfg:goats_16"])
def test_round_trip_keeps_every_event(tmp_path, spec):
    src, evs = _events(spec)
    buf = io.StringIO()
    n, names, _ = write_pyfg(src, buf, evs, range_sigma=0.3)
    assert n == len(evs)
    p = tmp_path / "rt.pyfg"
    p.write_text(buf.getvalue())
    back, evs2 = _events(f"pyfg:{p}")
    assert not back.problems
    assert len(evs2) == len(evs)
    for a, b in zip(evs, evs2):
        assert type(a) is type(b) and a.t == b.t
        if isinstance(a, RangeEvent):
            assert (a.anchor, a.range) == (b.anchor, b.range)
            assert b.sigma == (a.sigma if a.sigma is not None else 0.3)
        else:
            assert (a.dx, a.dy, a.dtheta) == (b.dx, b.dy, b.dtheta)
            assert b.cov == (a.cov if a.cov is not None else model_covariance(a))
    assert back.meta.start_pose == src.meta.start_pose
    assert [(k.id, k.x, k.y, k.sigma) for k in back.meta.known_anchors] == \
        [(k.id, k.x, k.y, k.sigma) for k in src.meta.known_anchors]
    assert back.meta.ground_truth.anchors == src.meta.ground_truth.anchors


def test_export_command_writes_pyfg(tmp_path, capsys):
    out = tmp_path / "o.pyfg"
    assert cli_main(["export", "sim?duration_s=5", "--format", "pyfg", "--out", str(out)]) == 0
    assert "(pyfg)" in capsys.readouterr().out
    head = out.read_text().splitlines()[0].split()
    assert head[0] == "VERTEX_SE2" and head[2] == "A0"


def test_gaps_and_disordered_stamps_are_reported(tmp_path):
    text = ("VERTEX_SE2 3 A0 0 0 0\nVERTEX_SE2 2 A1 1 0 0\nVERTEX_SE2 4 A2 1 0 0\nVERTEX_SE2 5 A3 1 0 0\n"
            "EDGE_SE2 2 A0 A1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 2 A0 A1 1 0 0 1 0 0 1 0 1\n"
            "EDGE_SE2 5 A2 A3 1 0 0 1 0 0 1 0 1\n")
    src = _open(tmp_path, text)
    evs = list(src)
    assert [e.t for e in evs] == [1.0, 3.0]  # chain order wins over stamps that go back
    c = src.problems.counts
    assert c["pose stamps out of chain order"] == 1 and c["pose without odometry into it"] == 1
    assert c["unused relative pose (loop closure or inter-robot)"] == 1  # the duplicate edge
    assert not src.problems.fatal


def test_truth_consistency_is_measured(tmp_path):
    one_frame = ("VERTEX_XY L0 3 4\nVERTEX_SE2 0 A0 0 0 0\nVERTEX_SE2 1 A1 0 0 0\n"
                 "EDGE_SE2 1 A0 A1 0 0 0 1 0 0 1 0 1\nEDGE_RANGE 1 A1 L0 5.5 1\n")
    assert _open(tmp_path, one_frame).meta.extra["truth_range_residual_median_m"] == pytest.approx(0.5)
    # the GOATS files: poses are the odometry chain from the origin, landmarks in the survey's frame
    assert open_source("pyfg:goats_15", CFG).meta.extra["truth_range_residual_median_m"] > 100


# -- several robots (issue 23): a CORA-style file, two robots sharing landmarks, ranging each other

def cora_graph(extra: str = "") -> str:
    """Robot A: poses A0..A20 at 1 s, a prior on A0; robot B: poses B0..B50 at 0.3 s from t = 0,
    no prior; landmarks L0, L1; each robot ranges both landmarks at every pose; A12 <-> B40
    (both at t = 12 s) and A20 <-> B50 (its own stamp, 15 s) are ranges between the robots."""
    lines = ["VERTEX_XY L0 0.0 0.0", "VERTEX_XY L1 10.0 0.0",
             "VERTEX_SE2:PRIOR 0.0 A0 1.0 2.0 0.0 1e-6 0 0 1e-6 0 1e-8"]
    for robot, n, dt, y in (("A", 21, 1.0, 2.0), ("B", 51, 0.3, -3.0)):
        for k in range(n):
            lines.append(f"VERTEX_SE2 {k * dt!r} {robot}{k} {1.0 + 0.2 * k!r} {y} 0.0")
        for k in range(1, n):
            lines.append(f"EDGE_SE2 {k * dt!r} {robot}{k - 1} {robot}{k} 0.2 0.0 0.0 1e-4 0 0 1e-4 0 1e-6")
        for k in range(n):
            lines.append(f"EDGE_RANGE {k * dt!r} {robot}{k} L0 {math.hypot(1.0 + 0.2 * k, y)!r} 0.01")
            lines.append(f"EDGE_RANGE {k * dt!r} L1 {robot}{k} {math.hypot(9.0 - 0.2 * k, y)!r} 0.04")
    lines += ["EDGE_RANGE 12.0 A12 B40 5.1 0.01", "EDGE_RANGE 15.0 A20 B50 5.0 0.0"]
    return "\n".join(lines) + "\n" + extra


def test_a_cora_style_file_gives_every_robot_by_default(tmp_path):
    src = _open(tmp_path, cora_graph())
    evs = list(src)
    assert all(a.t <= b.t for a, b in zip(evs, evs[1:]))
    between = [e for e in evs if isinstance(e, RobotRangeEvent)]
    assert [(e.t, e.robot, e.other, e.range, e.sigma) for e in between] == \
        [(12.0, "A", "B", 5.1, pytest.approx(0.1)), (15.0, "A", "B", 5.0, None)]
    odo = [e for e in evs if isinstance(e, OdometryEvent)]
    ranges = [e for e in evs if isinstance(e, RangeEvent)]
    assert sorted({e.robot for e in odo}) == sorted({e.robot for e in ranges}) == ["A", "B"]
    assert [sum(e.robot == r for e in odo) for r in "AB"] == [20, 50]
    assert [sum(e.robot == r for e in ranges) for r in "AB"] == [42, 102]
    assert {e.anchor for e in ranges} == {"0", "1"}
    meta = src.meta
    assert meta.robots == ["A", "B"]
    assert meta.start_poses == {"A": (1.0, 2.0, 0.0)} and meta.start_pose == (1.0, 2.0, 0.0)  # B: no prior
    gt = meta.ground_truth
    assert {r: len(t) for r, t in gt.robots.items()} == {"A": 21, "B": 51}
    assert gt.robots["B"].t[40] == pytest.approx(12.0) and gt.robots["B"].poses[40][1] == -3.0
    assert len(gt.trajectory) == 21  # the first robot's
    assert meta.extra["truth_range_residual_median_m"] < 1e-9  # each robot against its own truth
    assert src.problems.as_dict() == {"non-positive range variance": 1}  # A20 B50 states no sigma
    assert "2 between robots" in meta.description


def test_robot_option_keeps_one_robot_of_several_as_a_one_robot_stream(tmp_path):
    multi = list(_open(tmp_path, cora_graph()))
    for robot in "AB":
        one = _open(tmp_path, cora_graph(), f"?robot={robot}")
        evs = list(one)
        assert all(e.robot is None for e in evs) and not any(isinstance(e, RobotRangeEvent) for e in evs)
        assert one.meta.robots == [] and one.meta.start_poses == {} and one.meta.ground_truth.robots == {}
        # the same events as that robot's share of the joint stream, naming no robot
        mine = [dataclasses.replace(e, robot=None) for e in multi if not isinstance(e, RobotRangeEvent)
                and e.robot == robot]
        assert [event_key(e) for e in evs] == [event_key(e) for e in mine]
        assert one.problems.counts["unused range to another robot"] == 2
    assert _open(tmp_path, cora_graph(), "?robot=B").meta.start_pose is None


def test_a_file_of_one_robot_names_no_robot():
    for name in ("goats_15", "goats_16"):
        src = open_source(f"pyfg:{name}", CFG)
        assert all(e.robot is None for e in src) and src.meta.robots == [] and not src.meta.ground_truth.robots


def test_bad_multi_robot_input_is_counted_never_raised(tmp_path):
    bad = ("EDGE_RANGE 3.0 A3 C7 4.0 0.01\n"     # C has no pose in the file
           "EDGE_RANGE 3.0 C7 L0 4.0 0.01\n"     # nor here
           "EDGE_RANGE 3.0 A3 A5 1.0 0.01\n"     # two poses of one robot
           "VERTEX_SE2 3.0 A3 9.0 9.0 0.0\n")    # A3 again, elsewhere: the first kept
    src = _open(tmp_path, cora_graph(bad))
    evs = list(src)
    c = src.problems.counts
    assert c["range naming a robot with no poses"] == 2 and c["range between two poses of one robot"] == 1
    assert c["conflicting repeated vertex"] == 1 and not src.problems.fatal
    assert src.meta.robots == ["A", "B"] and src.meta.ground_truth.robots["A"].poses[3][0] == pytest.approx(1.6)
    assert sum(isinstance(e, RobotRangeEvent) for e in evs) == 2


def test_unstamped_robot_ranges_take_the_first_poses_time_and_say_when_the_other_differs(tmp_path):
    text = ("VERTEX_SE2 0 A0 0 0 0\nVERTEX_SE2 0 A1 1 0 0\nEDGE_SE2 0 A0 A1 1 0 0 1 0 0 1 0 1\n"
            "VERTEX_SE2 0 B0 0 5 0\nVERTEX_SE2 0 B1 1 5 0\nVERTEX_SE2 0 B2 2 5 0\n"
            "EDGE_SE2 0 B0 B1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 0 B1 B2 1 0 0 1 0 0 1 0 1\n"
            "EDGE_RANGE 0 A1 B1 5.0 0.01\nEDGE_RANGE 0 B2 A1 5.1 0.01\n")
    src = _open(tmp_path, text, "?dt=2")
    between = [e for e in src if isinstance(e, RobotRangeEvent)]
    assert [(e.t, e.robot, e.other) for e in between] == [(2.0, "A", "B"), (4.0, "B", "A")]
    assert src.problems.counts["robot-to-robot range between poses at different times"] == 1
    assert src.meta.robots == ["A", "B"] and src.meta.start_poses == {} and src.meta.start_pose is None


@pytest.mark.parametrize("spec", ["sim:multirobot?duration_s=20", "cora"])
def test_several_robots_round_trip_through_pyfg(tmp_path, spec):
    """export --format pyfg of several robots writes one chain per robot and the ranges between
    them, and pyfg: reads back every event, each robot's start pose and truth."""
    if spec == "cora":
        p0 = tmp_path / "cora.pyfg"
        p0.write_text(cora_graph())
        spec = f"pyfg:{p0}"
    src, evs = _events(spec)
    buf = io.StringIO()
    n, _, prefixes = write_pyfg(src, buf, evs, range_sigma=0.3)
    assert prefixes == {r: r for r in src.meta.robots}
    p = tmp_path / "rt.pyfg"
    p.write_text(buf.getvalue())
    back, evs2 = _events(f"pyfg:{p}")
    assert n == len(evs) == len(evs2) and back.meta.robots == src.meta.robots
    assert not set(back.problems.counts) - {"non-positive range variance"}
    for a, b in zip(evs, evs2):
        assert type(a) is type(b) and a.t == b.t
        if isinstance(a, RobotRangeEvent):
            assert (a.robot, a.other, a.range) == (b.robot, b.other, b.range)
        elif isinstance(a, RangeEvent):
            assert (a.robot, a.anchor, a.range) == (b.robot, b.anchor, b.range)
        else:
            assert (a.robot, a.dx, a.dy, a.dtheta) == (b.robot, b.dx, b.dy, b.dtheta)
    assert back.meta.start_poses == src.meta.start_poses
    for r, traj in src.meta.ground_truth.robots.items():
        got = back.meta.ground_truth.robots[r]
        assert np.allclose(got.poses, traj.poses_at(got.t), atol=1e-9)


def test_robot_prefixes_are_pyfg_names():
    from rosam.sources.pyfg_write import robot_prefixes
    assert robot_prefixes(["A", "B"]) == {"A": "A", "B": "B"}
    assert robot_prefixes(["r2", "r1", "L", "C"]) == {"C": "C", "L": "A", "r1": "B", "r2": "D"}
