"""ROS bags (ROS 1 and ROS 2) read without ROS: written here with rosbags, read back as events."""
import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from rosam.config import load_config  # noqa: E402
from rosam.core.errors import SourceError  # noqa: E402
from rosam.core.events import OdometryEvent, RangeEvent  # noqa: E402
from rosam.sources import open_source  # noqa: E402

ANCHOR_RANGE_MSG = "std_msgs/Header header\nfloat64 range\nuint8 anchor_id\n"


def _stamp(ts, t):
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))


def _odometry(ts, t, x, y, yaw, vel=(0.0, 0.0, 0.0), twist_cov=None, unset_pose=False):
    T = ts.types
    h = T["std_msgs/msg/Header"](stamp=_stamp(ts, t), frame_id="odom")
    q = (0.0, 0.0, 0.0, 1.0) if unset_pose else (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=0.0 if unset_pose else x, y=0.0 if unset_pose else y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
    cov = np.zeros(36)
    V = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](linear=V(x=vel[0], y=vel[1], z=0.0), angular=V(x=0.0, y=0.0, z=vel[2]))
    return T["nav_msgs/msg/Odometry"](
        header=h, child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=cov if twist_cov is None else np.asarray(twist_cov, dtype=float)))


def _range(ts, t, anchor, r):
    T = ts.types
    h = T["std_msgs/msg/Header"](stamp=_stamp(ts, t), frame_id=f"anchor_{anchor}")
    return T["sensor_msgs/msg/Range"](header=h, radiation_type=2, field_of_view=0.0, min_range=0.0,
                                      max_range=100.0, range=r)


def _path():
    # a quarter circle of radius 5 m, 1 m/s, odometry 10 Hz, ranges 20 Hz to two anchors
    t = np.arange(0, 7.8, 0.1)
    yaw = t / 5.0
    return t, 5 * np.sin(yaw), 5 * (1 - np.cos(yaw)), yaw


def test_ros2_bag_with_sensor_msgs_range(tmp_path):
    from rosbags.rosbag2 import Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "ros2bag"
    t, x, y, yaw = _path()
    with Writer(path, version=8) as w:
        co = w.add_connection("/wheel_odom", "nav_msgs/msg/Odometry", typestore=ts)
        cr = w.add_connection("/anchor_ranges", "sensor_msgs/msg/Range", typestore=ts)
        for i in range(len(t)):
            w.write(co, int(t[i] * 1e9), ts.serialize_cdr(_odometry(ts, t[i], x[i], y[i], yaw[i]), co.msgtype))
            for a, (ax, ay) in {"0": (0, 0), "1": (5, 5)}.items():
                r = math.hypot(x[i] - ax, y[i] - ay)
                w.write(cr, int((t[i] + 0.05) * 1e9), ts.serialize_cdr(_range(ts, t[i] + 0.05, a, r), cr.msgtype))
    src = open_source(f"bag:{path}", load_config())
    events = list(src)
    odo = [e for e in events if isinstance(e, OdometryEvent)]
    rng = [e for e in events if isinstance(e, RangeEvent)]
    assert len(odo) == len(t) - 1 and len(rng) == 2 * len(t)
    assert {e.anchor for e in rng} == {"0", "1"}
    assert sum(e.distance for e in odo) == pytest.approx(5 * yaw[-1], rel=1e-3)  # arc length
    assert sum(e.dheading for e in odo) == pytest.approx(yaw[-1], abs=1e-6)
    assert all(a.t <= b.t for a, b in zip(events, events[1:]))


def test_ros1_bag_with_the_seed_driver_message(tmp_path):
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(ANCHOR_RANGE_MSG, "uwb_driver/msg/AnchorRange"))
    Msg = ts.types["uwb_driver/msg/AnchorRange"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    path = tmp_path / "seed.bag"
    with Writer(path) as w:
        c = w.add_connection("/anchor_ranges", "uwb_driver/msg/AnchorRange", typestore=ts)
        for i in range(10):
            m = Msg(header=Header(seq=i, stamp=Time(sec=100 + i, nanosec=0), frame_id="base_link"),
                    range=1.0 + i, anchor_id=i % 3)
            w.write(c, (100 + i) * 10**9, ts.serialize_ros1(m, c.msgtype))
    src = open_source(f"bag:{path}", load_config())
    events = list(src)
    assert [e.anchor for e in events] == [str(i % 3) for i in range(10)]
    assert [e.range for e in events] == [1.0 + i for i in range(10)]
    assert events[0].t == 100.0


def test_bag_errors(tmp_path):
    with pytest.raises(SourceError, match="not found"):
        open_source(f"bag:{tmp_path / 'none.bag'}", load_config())
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(SourceError, match="cannot read bag"):
        open_source(f"bag:{junk}", load_config())


def _write_odometry_bag(path, messages):
    from rosbags.rosbag2 import Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8) as w:
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cr = w.add_connection("/anchor_ranges", "sensor_msgs/msg/Range", typestore=ts)
        for t, kw in messages:
            w.write(co, int(t * 1e9), ts.serialize_cdr(_odometry(ts, t, **kw), co.msgtype))
        w.write(cr, int(t * 1e9), ts.serialize_cdr(_range(ts, t, "0", 1.0), cr.msgtype))


def _twist_cov(var_vx, var_vy, var_w):
    c = np.zeros((6, 6))
    c[0, 0], c[1, 1], c[5, 5] = var_vx, var_vy, var_w
    return c.ravel()


def test_pose_deltas_keep_sideways_motion_and_twist_covariance(tmp_path):
    # a vehicle facing +x that moves along +y (body y: crabbing left), then turns
    path = tmp_path / "crab"
    msgs = [(10.0 + 0.1 * i, dict(x=0.0, y=0.05 * i, yaw=0.0, vel=(0.0, 0.5, 0.0), twist_cov=_twist_cov(0.01, 0.04, 0.0009)))
            for i in range(5)]
    msgs.append((10.5, dict(x=0.0, y=0.25, yaw=0.3, vel=(0.0, 0.5, 3.0))))  # no covariance stated
    _write_odometry_bag(path, msgs)
    odo = [e for e in open_source(f"bag:{path}", load_config()) if isinstance(e, OdometryEvent)]
    assert len(odo) == 5
    for e in odo[:4]:
        assert (e.dx, e.dtheta) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12))
        assert e.dy == pytest.approx(0.05)
        assert e.cov_matrix().diagonal() == pytest.approx([0.01 * 0.01, 0.04 * 0.01, 0.0009 * 0.01])
    assert odo[4].cov is None and odo[4].dtheta == pytest.approx(0.3)


def test_twist_only_publisher_is_integrated_with_lateral_velocity(tmp_path):
    path = tmp_path / "twist"
    msgs = [(5.0 + 0.5 * i, dict(x=0.0, y=0.0, yaw=0.0, vel=(1.0, 0.2, 0.0), unset_pose=True,
                                 twist_cov=_twist_cov(0.01, 0.01, 0.0001))) for i in range(4)]
    _write_odometry_bag(path, msgs)
    odo = [e for e in open_source(f"bag:{path}", load_config()) if isinstance(e, OdometryEvent)]
    assert len(odo) == 3
    for e in odo:
        assert (e.dx, e.dy, e.dtheta) == (pytest.approx(0.5), pytest.approx(0.1), 0.0)
        assert e.cov_matrix().diagonal() == pytest.approx([0.0025, 0.0025, 0.000025])
    # forcing pose deltas on the same bag: the unset poses never move
    forced = [e for e in open_source(f"bag:{path}?odom_from=pose", load_config()) if isinstance(e, OdometryEvent)]
    assert all(e.dx == 0.0 and e.dy == 0.0 for e in forced)
    with pytest.raises(SourceError, match="odom_from"):
        open_source(f"bag:{path}?odom_from=wheels", load_config())


def _two_robot_bag(path):
    """Robots r1 and r2 on /{robot}/odom, each ranging anchor 0 on /uwb/{robot}/0/range, r1 ranging r2
    on /uwb/r1/r2/range, their truth on /vicon/{robot}; a tag t3 without odometry ranging anchor 0."""
    from rosbags.rosbag2 import Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = np.arange(0.0, 3.0, 0.1)
    tracks = {"r1": (t, 0 * t, 0 * t), "r2": (t, 0 * t + 4.0, 0 * t)}  # both drive along x at 1 m/s
    with Writer(path, version=8) as w:
        c = {}
        for topic, kind in [("/r1/odom", "nav_msgs/msg/Odometry"), ("/r2/odom", "nav_msgs/msg/Odometry"),
                            ("/vicon/r1", "nav_msgs/msg/Odometry"), ("/vicon/r2", "nav_msgs/msg/Odometry"),
                            ("/uwb/r1/0/range", "sensor_msgs/msg/Range"), ("/uwb/r2/0/range", "sensor_msgs/msg/Range"),
                            ("/uwb/r1/r2/range", "sensor_msgs/msg/Range"), ("/uwb/t3/0/range", "sensor_msgs/msg/Range")]:
            c[topic] = w.add_connection(topic, kind, typestore=ts)
        for i, ti in enumerate(t):
            for r, (x, y, yaw) in tracks.items():
                msg = ts.serialize_cdr(_odometry(ts, ti, x[i], y[i], yaw[i]), "nav_msgs/msg/Odometry")
                w.write(c[f"/{r}/odom"], int(ti * 1e9), msg)
                w.write(c[f"/vicon/{r}"], int(ti * 1e9), msg)
                rng = _range(ts, ti + 0.05, "0", math.hypot(x[i], y[i]))
                w.write(c[f"/uwb/{r}/0/range"], int((ti + 0.05) * 1e9), ts.serialize_cdr(rng, "sensor_msgs/msg/Range"))
            rr = _range(ts, ti + 0.07, "r2", 4.0)
            w.write(c["/uwb/r1/r2/range"], int((ti + 0.07) * 1e9), ts.serialize_cdr(rr, "sensor_msgs/msg/Range"))
            tag = _range(ts, ti + 0.08, "0", 2.0)
            w.write(c["/uwb/t3/0/range"], int((ti + 0.08) * 1e9), ts.serialize_cdr(tag, "sensor_msgs/msg/Range"))


def test_a_bag_of_several_robots_names_them_and_their_ranges_to_each_other(tmp_path):
    from rosam.core.events import RobotRangeEvent
    path = tmp_path / "two"
    _two_robot_bag(path)
    src = open_source(f"bag:{path}?ranges=/uwb/{{robot}}/{{anchor}}/range&odom=/{{robot}}/odom&gt=/vicon/*",
                      load_config())
    evs = list(src)
    assert not src.problems and src.meta.robots == ["r1", "r2", "t3"]
    assert all(a.t <= b.t for a, b in zip(evs, evs[1:]))
    between = [e for e in evs if isinstance(e, RobotRangeEvent)]
    assert len(between) == 30 and {(e.robot, e.other, e.range) for e in between} == {("r1", "r2", 4.0)}
    odo = [e for e in evs if isinstance(e, OdometryEvent)]
    assert [sum(e.robot == r for e in odo) for r in ("r1", "r2")] == [29, 29]
    assert sum(e.distance for e in odo if e.robot == "r2") == pytest.approx(2.9)
    ranges = [e for e in evs if isinstance(e, RangeEvent)]
    assert {e.anchor for e in ranges} == {"0"} and [sum(e.robot == r for e in ranges) for r in ("r1", "r2", "t3")] == [30] * 3
    gt = src.meta.ground_truth
    assert set(gt.robots) == {"r1", "r2"} and gt.robots["r2"].poses[0][1] == 4.0 and gt.trajectory is gt.robots["r1"]
    # one robot's topics only: a one-robot stream, as before (its ranges name it, as the pattern does)
    one = open_source(f"bag:{path}?ranges=/uwb/r2/{{anchor}}/range&odom=/r2/odom&gt=/vicon/r2", load_config())
    evs1 = list(one)
    assert one.meta.robots == [] and not one.meta.ground_truth.robots
    assert len(evs1) == 59 and all(getattr(e, "robot", None) is None for e in evs1 if isinstance(e, OdometryEvent))
    # the robots= option names a robot without odometry: the tag's ranges stay ranges to anchors
    listed = open_source(f"bag:{path}?ranges=/uwb/{{robot}}/{{anchor}}/range&odom=/r1/odom&robots=r2", load_config())
    assert sum(isinstance(e, RobotRangeEvent) for e in listed) == 30 and listed.meta.robots == ["r2", "r1", "t3"]
    with pytest.raises(SourceError, match="names none"):
        open_source(f"bag:{path}?ranges=/uwb/r1/*/range&odom=/{{robot}}/odom", load_config())
    with pytest.raises(SourceError, match="no odometry topic matches"):
        open_source(f"bag:{path}?ranges=/uwb/{{robot}}/{{anchor}}/range&odom=/{{robot}}/wheels", load_config())
