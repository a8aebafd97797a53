"""Bags as they are recorded (a range topic per anchor, mocap truth) in, and the run as a ROS 2
bag (MCAP or sqlite3) out, read back with rosbags and with the mcap library."""
import collections
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from cli_helpers import metrics, one_line_error, run, run_quiet  # noqa: E402
from rosam.config import load_config  # noqa: E402
from rosam.core.errors import SourceError  # noqa: E402
from rosam.core.events import OdometryEvent, RangeEvent  # noqa: E402
from rosam.core.se2 import integrate  # noqa: E402
from rosam.core.source import Source, SourceMeta  # noqa: E402
from rosam.core.tum import read_tum  # noqa: E402
from rosam.sources import open_source  # noqa: E402
from rosam.sources.bag_topics import TopicPattern  # noqa: E402
from rosam.sources.logfile import write_log  # noqa: E402
from test_bag import _odometry, _stamp  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
SIM = "sim:default?duration_s=60&seed=3"
FIGURES = ["ate_online_m", "ate_final_m", "ate_refined_m", "range_residual_mean_m", "range_residual_std_m",
           "ranges_used", "ranges_rejected"]


def _range_msg(t, r):
    T = TS.types
    return T["sensor_msgs/msg/Range"](header=T["std_msgs/msg/Header"](stamp=_stamp(TS, t), frame_id="uwb_tag"),
                                      radiation_type=2, field_of_view=0.0, min_range=0.0, max_range=100.0, range=r)


def _truth_msg(kind, t, x, y, yaw):
    T = TS.types
    h = T["std_msgs/msg/Header"](stamp=_stamp(TS, t), frame_id="world")
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    if kind == "pose":
        return T["geometry_msgs/msg/PoseStamped"](header=h, pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.3), orientation=q))
    if kind == "odom":
        return _odometry(TS, t, x, y, yaw)
    tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.3), rotation=q)
    return T["geometry_msgs/msg/TransformStamped"](header=h, child_frame_id="robot", transform=tr)


TRUTH_TYPES = {"pose": "geometry_msgs/msg/PoseStamped", "odom": "nav_msgs/msg/Odometry",
               "transform": "geometry_msgs/msg/TransformStamped"}


def record_as_a_driver_would(path, source, truth_kind="pose", plugin=StoragePlugin.SQLITE3):
    """The sim's events as a bag: one /uwb/ID/distance topic per anchor, wheel odometry as a
    dead-reckoned nav_msgs/Odometry, the truth as mocap on /vicon/robot."""
    # sensor_msgs/Range holds a float32: the data as recorded is the rounded range
    events = [dataclasses.replace(e, range=float(np.float32(e.range))) if isinstance(e, RangeEvent) else e
              for e in source]
    with Writer(path, version=8, storage_plugin=plugin) as w:
        conns = {}
        co = w.add_connection("/wheel_odom", "nav_msgs/msg/Odometry", typestore=TS)
        pose = np.zeros(3)
        first = next(e for e in events if isinstance(e, OdometryEvent))
        w.write(co, int(first.t * 1e9), TS.serialize_cdr(_odometry(TS, first.t, 0.0, 0.0, 0.0), co.msgtype))
        for ev in events:
            if isinstance(ev, OdometryEvent):
                pose = integrate(pose, ev)
                w.write(co, int(ev.t * 1e9), TS.serialize_cdr(_odometry(TS, ev.t, *pose), co.msgtype))
            else:
                topic = f"/uwb/{ev.anchor}/distance"
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, "sensor_msgs/msg/Range", typestore=TS)
                w.write(conns[topic], int(ev.t * 1e9), TS.serialize_cdr(_range_msg(ev.t, ev.range), "sensor_msgs/msg/Range"))
        cg = w.add_connection("/vicon/robot", TRUTH_TYPES[truth_kind], typestore=TS)
        g = source.meta.ground_truth.trajectory
        for t, (x, y, yaw) in zip(g.t.tolist(), g.poses.tolist()):
            w.write(cg, int(t * 1e9), TS.serialize_cdr(_truth_msg(truth_kind, t, x, y, yaw), cg.msgtype))
    return events


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The same data twice: a driver-style bag and a rosam log (no start pose, no known
    anchors, no anchor truth: what the bag can carry)."""
    d = tmp_path_factory.mktemp("recorded")
    src = open_source(SIM, load_config())
    events = record_as_a_driver_would(d / "bag", src)
    g = src.meta.ground_truth
    meta = SourceMeta("sim-as-log", ground_truth=type(g)(g.trajectory))
    with open(d / "run.jsonl", "w") as f:
        write_log(Source(meta), f, events)
    return d, events


def test_topic_pattern_gives_the_ids():
    assert TopicPattern("/uwb/*/distance").ids("/uwb/A3/distance") == ("A3", None)
    assert TopicPattern("/uwb/*/distance").ids("/uwb/A3/x/distance") is None
    assert TopicPattern("/uwb/{robot}/{anchor}/range").ids("/uwb/r1/7/range") == ("7", "r1")
    assert TopicPattern("/ranges").ids("/ranges") == (None, None)
    assert TopicPattern("/ranges").ids("/ranges2") is None


def test_per_anchor_topics_and_mocap_truth_read_as_the_events(recorded):
    d, events = recorded
    src = open_source(f"bag:{d / 'bag'}?ranges=/uwb/*/distance&gt=/vicon/robot", load_config())
    got = list(src)
    assert not src.problems
    assert len(got) == len(events)
    ranges = [e for e in got if isinstance(e, RangeEvent)]
    want = [e for e in events if isinstance(e, RangeEvent)]
    assert [e.anchor for e in ranges] == [e.anchor for e in want]
    assert np.allclose([e.t for e in ranges], [e.t for e in want], atol=1e-9)  # stamps hold nanoseconds
    assert [e.range for e in ranges] == [e.range for e in want]
    assert len({e.anchor for e in ranges}) > 2
    gt = src.meta.ground_truth.trajectory
    assert len(gt) > 100 and "truth /vicon/robot" in src.meta.description


def test_a_recorded_bag_gives_the_figures_of_the_same_data_as_a_log(capsys, recorded, tmp_path):
    d, _ = recorded
    rc, _, err = run_quiet(capsys, "run", f"log:{d / 'run.jsonl'}", "-e", "rosam,ekf", "--out", tmp_path / "log")
    assert rc == 0, err
    rc, _, err = run_quiet(capsys, "run", f"bag:{d / 'bag'}?ranges=/uwb/*/distance&gt=/vicon/robot", "-e",
                           "rosam,ekf", "--out", tmp_path / "bag")
    assert rc == 0, err
    a, b = metrics(tmp_path / "log")["estimators"], metrics(tmp_path / "bag")["estimators"]
    for name in ("rosam", "ekf"):
        assert a[name]["ate_final_m"] is not None
        for k in FIGURES:
            # odometry goes through a dead-reckoned pose and back: equal to float round-off
            assert b[name][k] == pytest.approx(a[name][k], abs=1e-6), (name, k)


@pytest.mark.parametrize("kind", ["odom", "transform"])
def test_truth_from_odometry_or_transform_messages(tmp_path, kind):
    src = open_source("sim:default?duration_s=10&seed=1", load_config())
    record_as_a_driver_would(tmp_path / "bag", src, truth_kind=kind)
    bag = open_source(f"bag:{tmp_path / 'bag'}?ranges=/uwb/*/distance&odom=/wheel_odom&gt=/vicon/robot",
                      load_config())
    g, ref = bag.meta.ground_truth.trajectory, src.meta.ground_truth.trajectory
    assert np.allclose(g.poses, ref.poses, atol=1e-9) and np.allclose(g.t, ref.t, atol=1e-8)


def test_the_bag_is_streamed_not_read_whole(recorded):
    d, events = recorded
    src = open_source(f"bag:{d / 'bag'}?ranges=/uwb/*/distance", load_config())
    seen = []
    rows = src._rows

    def counting():
        for r in rows():
            seen.append(1)
            yield r
    src._rows = counting
    it = iter(src)
    next(it)
    # the first event is out after the warm-up and the reorder window, long before the end
    assert 0 < len(seen) < len(events) / 2


def test_bag_option_mistakes_are_one_line(capsys, recorded, tmp_path):
    d, _ = recorded
    for spec, words in [(f"bag:{d / 'bag'}?ranges=/lidar/*/points", ["no topic matches /lidar/*/points", "/uwb/"]),
                        (f"bag:{d / 'bag'}?ranges=/uwb/*/distance&gt=/mocap", ["no ground-truth topic /mocap"]),
                        (f"bag:{d / 'bag'}?ranges=/uwb/*/distance&gt=/uwb/0/distance", ["expected one of PoseStamped"]),
                        (f"bag:{d / 'bag'}?topics=/x", ["unknown bag option 'topics'"])]:
        rc, _, err = run_quiet(capsys, "run", spec, "-e", "deadreckoning", "--out", tmp_path / "o")
        one_line_error(rc, err, *words)
    with pytest.raises(SourceError):
        open_source(f"bag:{d / 'bag'}?ranges=/uwb/{{anchor}}/{{anchor}}", load_config())


# --- out ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plaza2_bag(tmp_path_factory):
    from rosam.cli import main
    d = tmp_path_factory.mktemp("bagout")
    rc = main(["run", "plaza2", "-e", "rosam,ekf", "--out", str(d / "res"), "--bag-out", str(d / "plaza2.mcap"),
               "--no-progress"])
    assert rc == 0
    return d


def _read(path):
    out = collections.defaultdict(list)
    with AnyReader([Path(path)], default_typestore=TS) as r:
        for conn, t, raw in r.messages():
            out[conn.topic].append((t, conn.msgtype, r.deserialize(raw, conn.msgtype)))
    return out


def test_plaza2_bag_out_has_every_topic_one_pose_per_online_estimate_and_the_tum_paths(plaza2_bag):
    d = plaza2_bag
    msgs = _read(d / "plaza2.mcap")
    for name in ("rosam", "ekf"):
        online = read_tum(d / "res" / f"trajectory_{name}_online.tum")
        poses = msgs[f"/rosam/{name}/pose"]
        assert len(poses) == len(online) > 1000
        assert poses[0][1] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        # log time and header stamp are the source's time of the estimate
        st = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, _, m in poses])
        assert np.allclose(st, online.t, atol=1e-8) and np.allclose([t * 1e-9 for t, _, _ in poses], online.t, atol=1e-8)
        cov = np.array(poses[-1][2].pose.covariance).reshape(6, 6)
        assert cov[0, 0] > 0 and cov[5, 5] > 0 and cov[2, 2] == 0
        for suffix in ("", "_refined", "_online"):
            tum = d / "res" / f"trajectory_{name}{suffix}.tum"
            if not tum.exists():
                assert f"/rosam/{name}/path{suffix}" not in msgs
                continue
            ref = read_tum(tum)
            (_, kind, path), = msgs[f"/rosam/{name}/path{suffix}"]
            assert kind == "nav_msgs/msg/Path"
            xy = np.array([[p.pose.position.x, p.pose.position.y] for p in path.poses])
            assert len(xy) == len(ref) and np.abs(xy - ref.xy).max() < 1e-6  # TUM keeps 6 decimals
        (_, kind, markers), = msgs[f"/rosam/{name}/anchors"]
        assert kind == "visualization_msgs/msg/MarkerArray" and len(markers.markers) == 2 * 4
    tf = msgs["/tf"]
    assert len(tf) == len(msgs["/rosam/rosam/pose"]) + len(msgs["/rosam/ekf/pose"])
    assert {m.transforms[0].child_frame_id for _, _, m in tf} == {"base_link", "ekf/base_link"}
    assert {m.transforms[0].header.frame_id for _, _, m in tf} == {"map"}
    assert len(msgs["/rosam/input/ranges"]) + len(msgs["/rosam/input/odom"]) - 1 == \
        metrics(d / "res")["events"]


def test_bag_out_is_plain_mcap_for_other_readers(plaza2_bag):
    from mcap.reader import make_reader
    with open(plaza2_bag / "plaza2.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {ch.topic: summary.statistics.channel_message_counts[i] for i, ch in summary.channels.items()}
    assert counts["/rosam/rosam/path"] == 1 and counts["/rosam/ekf/pose"] > 1000
    assert {s.name for s in summary.schemas.values()} >= {"geometry_msgs/msg/PoseWithCovarianceStamped",
                                                           "nav_msgs/msg/Path", "tf2_msgs/msg/TFMessage",
                                                           "visualization_msgs/msg/MarkerArray"}
    assert all(ch.message_encoding == "cdr" for ch in summary.channels.values())


def test_bag_out_replays_the_run(capsys, plaza2_bag, tmp_path):
    rc, _, err = run_quiet(capsys, "run", f"bag:{plaza2_bag / 'plaza2.mcap'}?gt=/rosam/input/truth", "-e", "ekf",
                           "--out", tmp_path / "replay")
    assert rc == 0, err
    a = metrics(plaza2_bag / "res")["estimators"]["ekf"]
    b = metrics(tmp_path / "replay")["estimators"]["ekf"]
    assert b["ranges_used"] == a["ranges_used"] and b["ranges_rejected"] == a["ranges_rejected"]
    for k in ("ate_final_m", "range_residual_mean_m", "range_residual_std_m"):
        # sensor_msgs/Range holds float32: ranges come back rounded to ~1e-7 m (ATE moved 1.4e-6 m)
        assert b[k] == pytest.approx(a[k], abs=1e-5), k


def test_bag_out_sqlite3_and_mistakes(capsys, tmp_path):
    rc, _, err = run_quiet(capsys, "run", "sim:default?duration_s=10", "-e", "ekf", "--out", tmp_path / "o",
                           "--bag-out", tmp_path / "run.db3")
    assert rc == 0, err
    msgs = _read(tmp_path / "run.db3")
    assert len(msgs["/rosam/ekf/pose"]) == len(read_tum(tmp_path / "o" / "trajectory_ekf_online.tum"))
    assert not list(tmp_path.glob(".run.db3*"))  # the staging folder is gone
    rc, _, err = run_quiet(capsys, "run", "sim:default?duration_s=5", "-e", "ekf", "--out", tmp_path / "o",
                           "--bag-out", tmp_path / "run.bag")
    one_line_error(rc, err, "must end in .mcap")
    rc, _, err = run_quiet(capsys, "run", "sim:default?duration_s=5", "-e", "ekf", "--out", tmp_path / "o",
                           "--bag-out", tmp_path / "nowhere" / "run.mcap")
    one_line_error(rc, err, "cannot write --bag-out")


def test_live_bag_out_with_a_wrong_name_fails_before_the_port_opens(capsys, tmp_path):
    rc, _, err = run(capsys, "live", "--port", tmp_path / "no-such-port", "--bag-out", tmp_path / "run.bag",
                     "--duration", "1")
    one_line_error(rc, err, "must end in .mcap")
    assert "no-such-port" not in err  # refused on its name, not on the missing port
