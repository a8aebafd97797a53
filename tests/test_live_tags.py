"""`rosam live` with several tags (issue 23): every tag followed by default, each pose line naming
its tag, per-tag TUM files, `--tag ID` keeping one, odometry given to one tag, a late tag added, a
silent one said; LinkTrack's tag-to-tag distances; and end to end through `rosam sim-device --tags`."""
from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rosam.config import load_config
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.source import KnownAnchor, Problems
from rosam.core.tum import read_tum
from rosam.live.bank import EstimatorBank
from rosam.live.config import LiveConfig
from rosam.live.decoder import StreamDecoder
from rosam.live.formats import makerfabs, nlink, trek1000
from rosam.live.loop import by_stamp
from rosam.replay import replay_poses

ANCHORS_M = {"0": (0.0, 0.0), "1": (12.0, 0.0), "2": (0.0, 9.0), "3": (12.0, 9.0)}


def _round(fmt, t, xy, tag):
    ranges = {a: float(np.hypot(xy[0] - p[0], xy[1] - p[1])) for a, p in ANCHORS_M.items()}
    return fmt.encode(t, ranges, tag_id=tag)


@pytest.mark.parametrize("fmt", [trek1000, nlink, makerfabs])
def test_every_parser_that_names_tags_gives_each_tags_id(fmt):
    from rosam.live.formats import make_parser
    p = make_parser(fmt.__name__.rsplit(".", 1)[-1])
    ev = [e for tag in ("0", "3", "7") for e in p.feed(_round(fmt, 0.0, (4.0, 5.0), tag), 1.0)]
    assert [e.robot for e in ev] == ["0"] * 4 + ["3"] * 4 + ["7"] * 4 and not p.problems


def test_linktrack_node_frames_give_tag_to_tag_distances_and_skip_anchor_to_anchor():
    from rosam.live.formats import make_parser
    from rosam.live.formats.nlink import ROLE_ANCHOR, ROLE_NODE, ROLE_TAG
    p = make_parser("nlink")
    ev = p.feed(nlink.encode_node_frame2(0.0, "3", [(ROLE_TAG, "5", 2.5), (ROLE_ANCHOR, "0", 3.25)]), 1.0)
    ev += p.feed(nlink.encode_node_frame2(0.0, "6", [(ROLE_NODE, "7", 1.5)], role=ROLE_NODE), 1.5)  # DR mode
    ev += p.feed(nlink.encode_node_frame2(0.0, "1", [(ROLE_ANCHOR, "2", 7.0)], role=ROLE_ANCHOR), 2.0)
    assert [(type(e), e.robot, getattr(e, "other", getattr(e, "anchor", None)), e.range) for e in ev] == [
        (RobotRangeEvent, "3", "5", 2.5), (RangeEvent, "3", "0", 3.25), (RobotRangeEvent, "6", "7", 1.5)]
    assert p.problems.counts == {"nlink: anchor-to-anchor distance": 1}


def _stream(live: LiveConfig, late_from: int = 10, odometry: bool = True, silent_after: int | None = None):
    """Two TREK1000 tags through the live decoder: tag 0 from the start, tag 1 from round
    ``late_from``; odometry lines (naming no robot) from the start."""
    notes: list[str] = []
    known = [KnownAnchor(a, x, y, 0.05) for a, (x, y) in ANCHORS_M.items()]
    dec = StreamDecoder("trek1000", live, known, problems=Problems(), notice=notes.append, announce_tags=True)
    batches = []
    for k in range(40):
        t = 100.0 + 0.1 * k
        if odometry:
            batches += by_stamp(dec.decode(t, "odom", b"ODOM,%f,0.05,0.0\n" % t))
        if silent_after is None or k < silent_after or k > 35:
            batches += by_stamp(dec.decode(t + 0.03, "uwb", _round(trek1000, t, (2.0 + 0.05 * k, 4.0), "0")))
        if k >= late_from:
            batches += by_stamp(dec.decode(t + 0.06, "uwb", _round(trek1000, t, (8.0, 1.0 + 0.2 * (k - late_from)), "1")))
    batches += by_stamp(dec.finish())
    return dec, batches, notes


def _run(dec, batches, names=("ekf",), start_pose=(2.0, 4.0, 0.0)):
    out = io.StringIO()
    bank = EstimatorBank(list(names), load_config(), Problems(), out=out, start_pose=start_pose)
    bank.start(dec.anchors_at_start or [], dec.tags.lead)
    for b in batches:
        bank.feed(b)
    return bank, [json.loads(line) for line in out.getvalue().splitlines()]


def test_every_tag_is_followed_a_late_one_added_and_odometry_is_the_first_tags(tmp_path):
    dec, batches, notes = _stream(LiveConfig())
    assert any("following every tag" in n for n in notes) and any("tag 1 appeared" in n for n in notes)
    odom = [e for b in batches for e in b.events if isinstance(e, OdometryEvent)]
    assert len(odom) == 40 and {e.robot for e in odom} == {"0"}  # held until tag 0's first range named it
    bank, lines = _run(dec, batches)
    assert [k for k in lines[0]] == ["estimator", "robot", "t", "x", "y", "theta", "cov"]
    by_tag = {r: [p for p in lines if p["robot"] == r] for r in ("0", "1")}
    assert len(by_tag["0"]) == 80  # a line per batch that named it: its 40 odometry and 40 range batches
    # tag 1 from its first range on (the EKF holds a tag without a start pose until its ranges fix one)
    assert 10 <= len(by_tag["1"]) <= 30 and by_tag["1"][0]["t"] >= 101.06 and len(lines) == 80 + len(by_tag["1"])
    assert by_tag["1"][-1]["x"] == pytest.approx(8.0, abs=0.3)  # tag 1 starts from its ranges, not tag 0's pose
    written = bank.finish(tmp_path / "run", lambda m: None)
    assert sorted(written) == ["ekf", "ekf_robot_0", "ekf_robot_1"]
    assert read_tum(written["ekf_robot_1"]).xy[-1] == pytest.approx([8.0, 1.0 + 0.2 * 29], abs=0.3)
    assert read_tum(written["ekf"]).xy.tolist() == read_tum(written["ekf_robot_0"]).xy.tolist()


def test_one_tag_picked_is_that_tag_alone_and_the_others_are_counted(tmp_path):
    dec, batches, notes = _stream(LiveConfig(tag="1"))
    assert dec.tags.others["0"] == 160 and dec.problems.counts["ranges from another tag"] == 160  # 40 rounds of 4
    assert {e.robot for b in batches for e in b.events} == {"1"}  # the odometry too: the followed tag's
    bank, lines = _run(dec, batches)
    assert {p["robot"] for p in lines} == {"1"}
    assert sorted(bank.finish(tmp_path / "run", lambda m: None)) == ["ekf"]  # one tag: RUN.NAME.tum alone


def test_tags_named_up_front_run_the_joint_form_and_leave_the_others_out():
    from rosam.live.loop import _start
    dec, batches, _ = _stream(LiveConfig(tags=["0", "1"]), odometry=False)
    bank = EstimatorBank(["rosam", "ekf"], load_config(), Problems(), out=io.StringIO())
    _start(bank, dec)
    assert type(bank.estimators["rosam"]).__name__ == "JointSmoother"  # one window over both tags
    assert type(bank.estimators["ekf"]).__name__ == "JointEKF"  # one state over both tags
    other, _, _ = _stream(LiveConfig(tags=["1", "5"]), odometry=False)
    assert other.tags.others == {"0": 160} and other.tags.lead == "1"


def test_a_stream_naming_no_tag_keeps_its_lines_and_odometry_unnamed():
    from rosam.live.formats import csv
    dec = StreamDecoder("csv", LiveConfig(), problems=Problems())
    ev = dec.decode(1.0, "odom", b"ODOM,1.0,0.05,0.0\n")
    assert ev == []  # held until a range says whether the stream names tags
    ev = dec.decode(1.1, "uwb", csv.encode(0, {"A": 3.0}))
    assert [(type(e), e.robot) for e in ev] == [(OdometryEvent, None), (RangeEvent, None)]
    assert [(type(e), e.robot) for e in dec.decode(1.2, "odom", b"ODOM,1.2,0.05,0.0\n")] == [(OdometryEvent, None)]


def test_a_silent_tag_is_said_and_counted_and_back():
    dec, batches, notes = _stream(LiveConfig(tag_silent_s=1.0), late_from=0, silent_after=15)
    assert dec.tags.silences == {"0": 1}
    assert any("tag 0 silent" in n for n in notes) and any("tag 0 is back" in n for n in notes)


def test_sim_device_refuses_tags_a_format_cannot_name():
    r = subprocess.run([sys.executable, "-m", "rosam", "sim-device", "--format", "dwm1001", "--scenario",
                        "tags?duration_s=1", "--tags", "2"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "names no tag" in r.stderr and "Traceback" not in r.stderr


@pytest.fixture(scope="module")
def tags_run(tmp_path_factory):
    """sim-device writing three TREK1000 tags, `rosam live` following every tag, then SIGINT."""
    d = tmp_path_factory.mktemp("tags")
    sim = subprocess.Popen(
        [sys.executable, "-m", "rosam", "sim-device", "--format", "trek1000", "--scenario", "tags?duration_s=24",
         "--tags", "3", "--speed", "4", "--gt", str(d / "gt.tum"), "--link", str(d / "uwb"), "--wait-reader", "300"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info = dict(sim.stdout.readline().strip().split(": ", 1) for _ in range(2))  # uwb:, start:
    out_f, err_f = open(d / "live.out", "w"), open(d / "live.err", "w")
    live = subprocess.Popen(
        [sys.executable, "-m", "rosam", "live", "--port", info["uwb"], "--format", "trek1000", "--estimator", "ekf",
         "--anchors", str(d / "gt.tum.anchors"), "--record", str(d / "run.jsonl"), "--duration", "900"],
        stdout=out_f, stderr=err_f, text=True)
    try:
        sim.communicate(timeout=600)  # its 6 s of real time, however slow the machine
        time.sleep(0.5)  # the last line through
        live.send_signal(signal.SIGINT)
        live.wait(timeout=300)
        out_f.close(), err_f.close()
    finally:
        for p in (sim, live):
            if p.poll() is None:
                p.kill()
    return dict(dir=d, rc=live.returncode, out=(d / "live.out").read_text(), err=(d / "live.err").read_text())


def test_e2e_every_tag_is_estimated_named_and_written(tags_run):
    r, d = tags_run, tags_run["dir"]
    assert r["rc"] == 0, r["err"]
    lines = [json.loads(line) for line in r["out"].splitlines()]
    assert "tag 2 appeared" in r["err"] and "tags: 0, 1, 2" in r["err"], r["err"]
    for tag in ("0", "1", "2"):
        mine = [p for p in lines if p["robot"] == tag]
        assert len(mine) > 100, r["err"]
        truth = read_tum(d / f"gt.tag_{tag}.tum")
        t = np.array([p["t"] for p in mine])
        keep = (t > truth.t[0] + 2.0) & (t <= truth.t[-1])  # after the first two seconds of each tag
        err = np.linalg.norm(np.array([[p["x"], p["y"]] for p in mine])[keep] - truth.positions_at(t[keep]), axis=1)
        assert np.median(err) < 0.25, (tag, np.median(err))
        assert len(read_tum(d / f"run.ekf_robot_{tag}.tum")) > 100
    assert (d / "run.ekf.tum").exists()


def test_e2e_replaying_a_multi_tag_run_gives_its_pose_lines(tags_run):
    live = [json.loads(line) for line in tags_run["out"].splitlines()]
    assert replay_poses(tags_run["dir"] / "run.jsonl", load_config(), ["ekf"]) == live
