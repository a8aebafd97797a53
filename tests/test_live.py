"""`rosam live` and `rosam sim-device`: recording round trip, and end to end through a pty.

The end-to-end test runs the real commands as subprocesses: sim-device writes DWM1001 `lec`
lines (anchor positions in the lines, garbage lines, outliers, one unplug/replug) and
odometry on a second pty; live finds the format by itself (--format auto, the default), runs
every available estimator, records, and is stopped with SIGINT. Then: poses near ground truth, every chunk that arrived is in the recording,
and replaying the recording gives the very same poses.
"""
from __future__ import annotations

import base64
import importlib
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rosam.config import load_config
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import KnownAnchor, Problems
from rosam.core.tum import read_tum
from rosam.estimators import ESTIMATORS
from rosam.live.config import LiveConfig
from rosam.live.decoder import StreamDecoder
from rosam.live.formats import dwm1001, nlink
from rosam.replay import replay_batches, replay_poses
from rosam.live.recording import RecordingWriter
from rosam.sources.logfile import open_log


def _available(names):
    out = []
    for n in names:
        module, cls, _, _ = ESTIMATORS[n]
        try:
            getattr(importlib.import_module(module), cls)
            out.append(n)
        except (ImportError, AttributeError):
            pass
    return out


def _write_recording(path, fmt, chunks, binary=False, **kw):
    w = RecordingWriter(path, fmt, binary, LiveConfig(), port="/dev/null", **kw)
    for t, port, data in chunks:
        w.chunk(t, port, data)
    return w


def test_recording_replays_the_same_events_and_survives_a_torn_last_line(tmp_path):
    anchors = {"1A00": (0.0, 0.0, 2.0), "1A01": (5.0, 0.0, 2.0)}
    line = dwm1001.encode(0, {"1A00": 3.0, "1A01": 4.0}, anchors, tag=(1, 2, 0.3))
    chunks = [(10.0, "odom", b"ODOM,1,0.1,0.0\n"), (10.5, "uwb", b"garbage\r\n" + line[:20]),
              (10.6, "uwb", line[20:]), (11.0, "odom", b"ODOM,2,0.1,0.01\n"), (11.2, "uwb", line)]
    path = tmp_path / "rec.jsonl"
    w = _write_recording(path, "dwm1001", chunks[:3], start_pose=(1.0, 2.0, 0.5))
    w.marker(10.7, "uwb", "reopened")
    for c in chunks[3:]:
        w.chunk(*c)
    w.close()
    with open(path, "a") as f:
        f.write('{"t": 12.0, "port": "uwb", "da')  # a crash mid-line
    direct = StreamDecoder("dwm1001", LiveConfig())
    expected = [e for t, p, d in chunks[:3] for e in direct.decode(t, p, d)]
    direct.reopened("uwb")
    expected += [e for t, p, d in chunks[3:] for e in direct.decode(t, p, d)]
    src = open_log(str(path), {}, load_config())
    got = list(src)
    assert got == expected
    assert [type(e) for e in got] == [OdometryEvent, RangeEvent, RangeEvent, OdometryEvent, RangeEvent, RangeEvent]
    assert src.problems.counts["recording: broken line"] == 1
    assert src.problems.counts["dwm1001: unknown line"] == 1
    assert {a.id for a in src.meta.known_anchors} == {"1A00", "1A01"}
    assert src.meta.start_pose == (1.0, 2.0, 0.5)
    assert [b.t for b in replay_batches(src)] == [10.0, 10.6, 11.0, 11.2]


def test_binary_recording_roundtrip_and_anchors_file_wins(tmp_path):
    frame = nlink.encode(0, {"0": 1.25, "1": 2.5})
    path = tmp_path / "rec.jsonl"
    _write_recording(path, "nlink", [(1.0, "uwb", frame[:60]), (1.1, "uwb", frame[60:])], binary=True,
                     file_anchors=[KnownAnchor("0", 1.0, 2.0, 0.05)]).close()
    assert '"b64"' in path.read_text()
    src = open_log(str(path), {}, load_config())
    assert [(e.t, e.anchor, e.range) for e in src] == [(1.1, "0", 1.25), (1.1, "1", 2.5)]
    assert src.meta.known_anchors == [KnownAnchor("0", 1.0, 2.0, 0.05)]


def test_decoder_counts_anchors_announced_after_start():
    dec = StreamDecoder("dwm1001", LiveConfig(tag_height=0.3), problems=Problems())
    a = {"1A00": (0, 0, 2), "1A01": (5, 0, 2)}
    dec.decode(1.0, "uwb", dwm1001.encode(0, {"1A00": 3.0}, a))
    dec.decode(2.0, "uwb", dwm1001.encode(0, {"1A00": 3.0, "1A01": 3.0}, a))
    assert [x.id for x in dec.anchors_at_start] == ["1A00"]
    assert dec.problems.counts["anchor announced after start"] == 1


def _median_error(poses, gt):
    t = np.array([p["t"] for p in poses])
    xy = np.array([[p["x"], p["y"]] for p in poses])
    keep = (t >= gt.t[0]) & (t <= gt.t[-1])
    return float(np.median(np.linalg.norm(xy[keep] - gt.positions_at(t[keep]), axis=1)))


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    names = _available(["rosam", "ekf"])
    if not names:
        pytest.skip("neither the rosam nor the ekf estimator is importable yet")
    d = tmp_path_factory.mktemp("live")
    link = d / "uwb"
    sim = subprocess.Popen(
        [sys.executable, "-m", "rosam", "sim-device", "--format", "dwm1001", "--scenario", "default?duration_s=30",
         "--speed", "2", "--gt", str(d / "gt.tum"), "--odom", "--link", str(link), "--wait-reader", "300",
         "--garbage", "0.05", "--outliers", "0.02", "--unplug-at", "12", "--seed", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info = dict(sim.stdout.readline().strip().split(": ", 1) for _ in range(3))
    out_f, err_f = open(d / "live.out", "w"), open(d / "live.err", "w")  # a pipe could fill and block
    live = subprocess.Popen(
        [sys.executable, "-m", "rosam", "live", "--port", info["uwb"], "--odom-port", info["odom"],
         "--estimator", ",".join(names), "--record", str(d / "run.jsonl"),  # --format auto, the default
         "--start-pose", info["start"], "--duration", "900", "--bag-out", str(d / "run.mcap")],
        stdout=out_f, stderr=err_f, text=True)
    try:
        sim_out, sim_err = sim.communicate(timeout=600)  # its 15 s of real time, however slow the machine
        time.sleep(0.5)  # let the last line through
        t_sig = time.monotonic()
        live.send_signal(signal.SIGINT)
        live.wait(timeout=300)
        stop_s = time.monotonic() - t_sig
        out_f.close(), err_f.close()
        out, err = (d / "live.out").read_text(), (d / "live.err").read_text()
    finally:
        for p in (sim, live):
            if p.poll() is None:
                p.kill()
    return dict(names=names, dir=d, out=out, err=err, rc=live.returncode, stop_s=stop_s,
                sim_err=sim_err, gt=read_tum(d / "gt.tum"))


def test_e2e_poses_near_ground_truth(live_run):
    r = live_run
    assert r["rc"] == 0, r["err"]
    assert "port back after a gap" in r["err"], r["err"]  # the unplug happened and was survived
    assert "broken" in r["err"]  # the garbage was counted
    assert "device format dwm1001 found" in r["err"]  # --format auto said what it found
    poses = [json.loads(line) for line in r["out"].splitlines()]
    for name in r["names"]:
        mine = [p for p in poses if p["estimator"] == name]
        assert len(mine) > 300, r["err"] + r["sim_err"]
        assert all(np.isfinite([p["x"], p["y"], p["theta"]]).all() for p in mine)
        err = _median_error(mine, r["gt"])
        print(f"{name}: median error {err:.3f} m")
        assert err <= 0.10, f"{name}: median error {err:.3f} m"
        assert (r["dir"] / f"run.{name}.tum").stat().st_size > 0


def test_e2e_stops_quickly_on_sigint(live_run):
    assert live_run["stop_s"] < 15.0  # the drain budget is 0.8 s; 5x a loaded machine's stop


def test_e2e_every_chunk_that_arrived_is_recorded(live_run):
    recs = [json.loads(line) for line in (live_run["dir"] / "run.jsonl").read_text().splitlines()]
    chunks = [x for x in recs if "data" in x or "b64" in x]
    n_read = int(live_run["err"].split(" chunks read")[0].rsplit(" ", 1)[-1])
    assert len(chunks) == n_read
    assert recs[0]["format"] == "rosam-recording" and recs[0]["device_format"] == "auto"
    assert any(x.get("event") == "reopened" for x in recs)
    uwb = "".join(x["data"] if "data" in x else base64.b64decode(x["b64"]).decode("latin-1")
                  for x in chunks if x["port"] == "uwb")
    assert uwb.count("DIST,4,") > 300


def test_e2e_replay_gives_the_same_poses(live_run):
    live = [json.loads(line) for line in live_run["out"].splitlines()]
    path = live_run["dir"] / "run.jsonl"
    replayed = replay_poses(path, load_config(), live_run["names"])
    # each estimator's lines, in order (each runs on its own thread live: the interleaving of
    # the two estimators' lines follows their speeds, not the batches)
    for name in live_run["names"]:
        mine = [p for p in live if p["estimator"] == name]
        assert mine and [p for p in replayed if p["estimator"] == name] == mine, name
    assert len(replayed) == len(live)
    # ... and so does the shared runner, as `rosam run log:FILE` uses it (online poses are
    # recorded after each odometry event there: compare at those times).
    from rosam.core.source import EstimatorContext
    from rosam.estimators import make_estimator
    from rosam.runner import run_estimators
    config = load_config()
    src = open_log(str(path), {}, config)
    ctx = EstimatorContext.from_meta(src.meta)
    result = run_estimators(src, {n: make_estimator(n, config, ctx) for n in live_run["names"]})
    for name, run in result.runs.items():
        online = run.online.trajectory()
        by_t = {p["t"]: p for p in live if p["estimator"] == name}
        last = {t: pose for t, pose in zip(online.t, online.poses)}  # last pose at each stamp
        common = [t for t in last if t in by_t]
        assert len(common) > 100
        for t in common:
            assert np.allclose(last[t], [by_t[t]["x"], by_t[t]["y"], by_t[t]["theta"]], atol=1e-9), name


def test_e2e_bag_out_has_one_pose_per_online_estimate_and_the_final_paths(live_run):
    """`rosam live --bag-out`: every pose line live printed is a PoseWithCovarianceStamped and a
    /tf in the bag, the input ranges and odometry are in it, and each final path is the TUM file."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    r = live_run
    assert f"bag written to {r['dir'] / 'run.mcap'}" in r["err"], r["err"]
    msgs: dict[str, list] = {}
    with AnyReader([r["dir"] / "run.mcap"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as rd:
        for conn, t, raw in rd.messages():
            msgs.setdefault(conn.topic, []).append((t, rd.deserialize(raw, conn.msgtype)))
    printed = [json.loads(line) for line in r["out"].splitlines()]
    assert msgs["/rosam/input/ranges"] and msgs["/rosam/input/odom"]
    assert len(msgs["/tf"]) == len(printed)
    for name in r["names"]:
        mine = [p for p in printed if p["estimator"] == name]
        poses = msgs[f"/rosam/{name}/pose"]
        assert len(poses) == len(mine) > 300
        last = poses[-1][1].pose.pose.position
        assert (last.x, last.y) == pytest.approx((mine[-1]["x"], mine[-1]["y"]), abs=1e-9)
        (_, path), = msgs[f"/rosam/{name}/path"]
        tum = read_tum(r["dir"] / f"run.{name}.tum")
        xy = np.array([[q.pose.position.x, q.pose.position.y] for q in path.poses])
        assert len(xy) == len(tum) and np.allclose(xy, tum.poses[:, :2], atol=1e-6)
