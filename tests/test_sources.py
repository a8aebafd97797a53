"""Every source yields well-formed events in non-decreasing time; Plaza counts; log round trip."""
import json
import math

import numpy as np

import pytest

from rosam.config import load_config
from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import Problems
from rosam.core.stream import checked_events
from rosam.sources import open_source, split_spec
from rosam.sources.logfile import write_log


def _check_well_formed(events):
    last = -math.inf
    n_odom = n_range = 0
    for ev in events:
        assert isinstance(ev, (RangeEvent, OdometryEvent))
        assert math.isfinite(ev.t) and ev.t >= last
        last = ev.t
        if isinstance(ev, RangeEvent):
            assert isinstance(ev.anchor, str) and ev.anchor
            assert math.isfinite(ev.range) and ev.range >= 0
            n_range += 1
        else:
            assert math.isfinite(ev.distance) and math.isfinite(ev.dheading)
            n_odom += 1
    return n_odom, n_range


@pytest.mark.parametrize("name, n_odom, n_range", [("plaza1", 9657, 3529), ("plaza2", 4090, 1816)])
def test_plaza_counts_and_time_order(name, n_odom, n_range):
    src = open_source(name, load_config())
    assert _check_well_formed(src) == (n_odom, n_range)
    assert set(src.meta.ground_truth.anchors) == {"0", "1", "5", "6"}
    assert src.meta.start_pose is not None
    assert not src.meta.known_anchors  # Plaza gives the estimators no anchor knowledge


def test_plaza2_start_heading_comes_from_drp_not_gt():
    from rosam.sources.plaza import _load

    src = open_source("plaza2", load_config())
    _, _, mat = _load("Plaza2")
    assert src.meta.start_pose == tuple(float(v) for v in mat["DRp"][0, 1:4])
    # the shipped GT heading is DRp's turned by pi (it points backwards); the source turns it
    # back, so the two now agree, and the raw file's still differ by ~pi
    gt_heading = src.meta.ground_truth.trajectory.poses[0, 2]
    assert abs(math.remainder(src.meta.start_pose[2] - gt_heading, 2 * math.pi)) < 1e-6
    assert abs(math.remainder(src.meta.start_pose[2] - float(mat["GT"][0, 3]), 2 * math.pi)) > 2.5


def test_sim_default_well_formed():
    pytest.importorskip("rosam.sources.sim")
    src = open_source("sim", load_config())
    n_odom, n_range = _check_well_formed(src)
    assert n_odom > 0 and n_range > 0


@pytest.mark.parametrize("spec", ["nosuch", "log", "log:/nonexistent/file.jsonl"])
def test_bad_source_is_a_source_error(spec):
    with pytest.raises(SourceError):
        open_source(spec, load_config())


def test_split_spec():
    assert split_spec("plaza1") == ("plaza1", None, {})
    assert split_spec("sim:nlos?seed=3&duration_s=10") == ("sim", "nlos", {"seed": "3", "duration_s": "10"})
    assert split_spec("sim?seed=3") == ("sim", None, {"seed": "3"})
    assert split_spec("log:/tmp/a b.jsonl") == ("log", "/tmp/a b.jsonl", {})


def test_log_round_trip_is_exact(tmp_path):
    src = open_source("plaza2", load_config())
    path = tmp_path / "p2.jsonl"
    with open(path, "w") as f:
        write_log(src, f)
    back = open_source(f"log:{path}", load_config())
    assert list(back) == list(src)
    gt0, gt1 = src.meta.ground_truth, back.meta.ground_truth
    assert (gt0.trajectory.poses == gt1.trajectory.poses).all()
    assert gt0.anchors == gt1.anchors and gt0.valid_from == gt1.valid_from
    assert back.meta.start_pose == src.meta.start_pose
    assert not back.problems


def _write(path, lines):
    path.write_text("".join(lines))


def test_log_malformed_and_truncated_lines_are_counted_not_fatal_to_reading(tmp_path):
    header = json.dumps({"format": "rosam-log", "version": 1, "meta": {"name": "x"}}) + "\n"
    good = [json.dumps({"type": "odom", "t": i * 0.1, "distance": 0.1, "dheading": 0.0}) + "\n" for i in range(5)]
    path = tmp_path / "bad.jsonl"
    _write(path, [header, good[0], "not json\n", good[1], '{"type": "range", "t": 1}\n', good[2],
                  '{"type": "odom", "t": 0.5, "dista'])
    src = open_source(f"log:{path}", load_config())
    events = list(src)
    assert len(events) == 3  # nothing that was readable is lost
    assert src.problems.counts["malformed line"] == 2
    assert src.problems.counts["truncated last line"] == 1
    assert src.problems.fatal
    assert any(f"{path}:3:" in m for m in src.problems.messages)


def test_log_bad_header(tmp_path):
    path = tmp_path / "h.jsonl"
    path.write_text("hello\n")
    with pytest.raises(SourceError, match=":1:"):
        open_source(f"log:{path}", load_config())
    path.write_text(json.dumps({"format": "other"}) + "\n")
    with pytest.raises(SourceError, match="unknown log format"):
        open_source(f"log:{path}", load_config())


def test_stream_guard_drops_and_counts_bad_events():
    events = [OdometryEvent.unicycle(0.0, 0.1, 0.0), RangeEvent(0.1, "a", float("nan")), RangeEvent(0.2, "a", -1.0),
              RangeEvent(0.3, "a", 2.0), OdometryEvent.unicycle(0.25, 0.1, 0.0), OdometryEvent.unicycle(float("inf"), 0, 0),
              OdometryEvent.unicycle(0.4, float("nan"), 0.0), RangeEvent(0.5, "a", 2.0, sigma=-1.0)]
    p = Problems()
    out = list(checked_events(events, p))
    assert [e.t for e in out] == [0.0, 0.3, 0.5]
    assert out[-1].sigma is None
    assert p.counts["invalid range"] == 2
    assert p.counts["time going backwards"] == 1
    assert p.counts["non-finite time"] == 1
    assert p.counts["invalid odometry"] == 1


def test_log_v1_odometry_still_reads_and_v2_keeps_lateral_motion_and_covariance(tmp_path):
    from rosam.core.events import OdometryEvent
    from rosam.sources.logfile import event_from_json, event_to_json

    v1 = event_from_json({"type": "odom", "t": 1.0, "distance": 0.5, "dheading": 0.1})
    assert v1 == OdometryEvent.unicycle(1.0, 0.5, 0.1)
    ev = OdometryEvent(2.0, 0.1, 0.9, -0.02, ((0.01, 0, 0), (0, 0.02, 0), (0, 0, 0.001)))
    back = event_from_json(event_to_json(ev))
    assert back == ev and back.cov_matrix()[1, 1] == 0.02


@pytest.mark.parametrize("spec", ["pyfg:goats_15", "pyfg:goats_16"])
def test_pyfg_goats_well_formed_with_truth(spec):
    src = open_source(spec, load_config())
    n_odom, n_range = _check_well_formed(src)
    assert n_odom > 0 and n_range > 0 and not src.problems
    assert src.meta.ground_truth is not None and src.meta.ground_truth.anchors


def test_plaza_truth_read_from_the_cache_equals_the_mat_file(tmp_path, monkeypatch):
    """The .mat arrays kept in the user's cache are the file's, and a cache that cannot be
    written or read is only a slower start."""
    from scipy.io import loadmat

    from rosam.sources import plaza

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    mat = plaza.plaza_data_dir() / "Plaza2_.mat"
    raw = loadmat(mat)
    first = plaza._read_mat(mat)   # reads the file, keeps the arrays
    assert plaza._cache_file(mat).exists()
    second = plaza._read_mat(mat)  # from the cache
    for k in plaza.MAT_ARRAYS:
        assert np.array_equal(first[k], raw[k]) and np.array_equal(second[k], raw[k]), k
    for damaged in (b"truncated", plaza._cache_file(mat).read_bytes()[:200]):  # read around
        plaza._cache_file(mat).write_bytes(damaged)
        assert np.array_equal(plaza._read_mat(mat)["GT"], raw["GT"])
    monkeypatch.setenv("XDG_CACHE_HOME", "/proc/no-such-dir")  # unwritable
    assert np.array_equal(plaza._read_mat(mat)["DRp"], raw["DRp"])


# -- log format v3: several robots (issue 23)

def _cora(tmp_path):
    from test_pyfg import cora_graph
    p = tmp_path / "cora.pyfg"
    p.write_text(cora_graph())
    return f"pyfg:{p}"


@pytest.mark.parametrize("kind", ["pyfg", "sim"])
def test_log_v3_round_trip_of_several_robots_through_rosam_export(tmp_path, kind):
    from rosam.cli import main as cli_main
    spec = _cora(tmp_path) if kind == "pyfg" else "sim:multirobot?duration_s=20"
    src = open_source(spec, load_config())
    out = tmp_path / "multi.jsonl"
    assert cli_main(["export", spec, "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["version"] == 3 and header["meta"]["robots"] == src.meta.robots
    assert {json.loads(line)["type"] for line in lines[1:]} == {"odom", "range", "robot_range"}
    back = open_source(f"log:{out}", load_config())
    # what export wrote: the stream guard's events (it drops a range that noise took below zero)
    assert list(back) == list(checked_events(src, Problems(), load_config().input)) and not back.problems
    m0, m1 = src.meta, back.meta
    assert m1.robots == m0.robots and m1.start_poses == m0.start_poses and m1.start_pose == m0.start_pose
    for r, traj in m0.ground_truth.robots.items():
        assert np.array_equal(m1.ground_truth.robots[r].t, traj.t)
        assert np.array_equal(m1.ground_truth.robots[r].poses, traj.poses)


def test_a_one_robot_log_stays_version_2_and_keeps_a_named_tag(tmp_path):
    from rosam.core.source import Source, SourceMeta
    from rosam.sources.logfile import event_from_json, event_to_json
    src = open_source(_cora(tmp_path) + "?robot=A", load_config())
    path = tmp_path / "a.jsonl"
    with open(path, "w") as f:
        write_log(src, f)
    header = json.loads(path.read_text().splitlines()[0])
    assert header["version"] == 2 and "robots" not in header["meta"] and "robots" not in header["meta"]["ground_truth"]
    assert '"robot"' not in path.read_text()
    # a one-tag stream's tag is an optional key, as a signal is: readers that predate it ignore it
    tagged = RangeEvent(1.0, "0CA8", 4.2, robot="T1")
    assert event_to_json(tagged)["robot"] == "T1" and event_from_json(event_to_json(tagged)) == tagged
    one = Source(SourceMeta("x"), [tagged])
    with open(path, "w") as f:
        write_log(one, f)
    assert json.loads(path.read_text().splitlines()[0])["version"] == 2
    assert list(open_source(f"log:{path}", load_config())) == [tagged]


def test_log_v3_bad_robots_are_counted_not_fatal(tmp_path):
    header = {"format": "rosam-log", "version": 3, "meta": {"name": "x", "robots": ["A", "B", "A"]}}
    recs = [{"type": "odom", "t": 0.1, "dx": 0.1, "dy": 0.0, "dtheta": 0.0, "cov": None, "robot": "A"},
            {"type": "range", "t": 0.2, "anchor": "0", "range": 3.0, "sigma": None, "robot": "C"},
            {"type": "robot_range", "t": 0.3, "robot": "A", "other": "C", "range": 2.0, "sigma": None},
            {"type": "robot_range", "t": 0.4, "robot": "A", "other": "", "range": 2.0, "sigma": None},
            {"type": "robot_range", "t": 0.5, "robot": "A", "range": 2.0}]
    path = tmp_path / "bad.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in [header] + recs))
    src = open_source(f"log:{path}", load_config())
    evs = list(src)
    assert len(evs) == 3 and src.meta.robots == ["A", "B"]
    c = src.problems.counts
    assert c["robot listed twice"] == 1 and c["robot not in the header"] == 1 and c["malformed line"] == 2
    path.write_text(json.dumps({"format": "rosam-log", "version": 4, "meta": {}}) + "\n")
    with pytest.raises(SourceError, match="reads 1, 2, 3"):
        open_source(f"log:{path}", load_config())
    path.write_text(json.dumps({"format": "rosam-log", "version": 3, "meta": {"start_poses": {"A": [1, 2]}}}) + "\n")
    with pytest.raises(SourceError, match="malformed header"):
        open_source(f"log:{path}", load_config())
