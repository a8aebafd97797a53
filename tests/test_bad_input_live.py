"""Issue 12, `rosam live`: options checked at start, a device absent at start, a garbage-only
port's recording bounded, and a soak run on the virtual device with faults (unplug, garbage
bursts, odometry clock jumps, a device that appears late, SIGHUP to stop), bounded in time."""
from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import run_cli


def one_line_error(r, *words):
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rosam: error:"), r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


@pytest.fixture
def anchors_file(tmp_path):
    def make(text):
        p = tmp_path / "anchors.csv"
        p.write_text(text)
        return p
    return make


@pytest.mark.parametrize("extra, words", [
    (["--odom-port", "udp:99999"], ["udp:99999", "1..65535"]),
    (["--odom-port", "udp:0"], ["1..65535"]),
    (["--tum-dir", "/nonexistent/dir"], ["--tum-dir", "does not exist"]),
    (["--record", "/nonexistent/dir/run.jsonl"], ["--record", "does not exist"]),
    (["--start-pose", "nan,0,0"], ["--start-pose", "finite"]),
    (["--start-pose", "1,2"], ["--start-pose", "X,Y,THETA"]),
    (["--duration", "-3"], ["--duration"]),
    (["--baud", "0"], ["--baud"]),
])
def test_bad_live_option_fails_at_start(tmp_path, extra, words):
    t0 = time.monotonic()
    r = run_cli("live", "--port", tmp_path / "nodevice", "--format", "csv", "--estimator", "ekf", *extra, timeout=600)
    one_line_error(r, *words)
    assert time.monotonic() - t0 < 150  # at start, not after a wait for the device (its own bound: 5x a loaded start)


@pytest.mark.parametrize("text, words", [
    ("A,nan,0\nB,1,1\n", ["non-finite position"]),
    ("A,0,0,inf\n", ["sigma inf"]),
    ("# only a comment\n\n", ["lists no anchor"]),
    ("A,0,0\nA,1,1\n", ["given twice"]),
])
def test_bad_anchors_file_fails_at_start(tmp_path, anchors_file, text, words):
    r = run_cli("live", "--port", tmp_path / "nodevice", "--format", "csv", "--estimator", "ekf",
                "--anchors", anchors_file(text), timeout=600)
    one_line_error(r, "anchors file", *words)


def test_absent_device_is_waited_for_then_reported(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[live]\nstart_wait_s = 1.0\n")
    t0 = time.monotonic()
    r = run_cli("live", "--port", tmp_path / "nodevice", "--format", "csv", "--estimator", "ekf",
                "--config", cfg, timeout=600)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "waiting up to 1 s" in r.stderr and "waited 1 s" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("rosam: error: cannot open serial port")
    assert time.monotonic() - t0 < 150  # the 1 s wait, then out: not the default wait


def test_garbage_only_port_stops_being_recorded():
    import queue

    from rosam.core.source import Problems
    from rosam.live.config import LiveConfig
    from rosam.live.decoder import StreamDecoder
    from rosam.live.loop import Ingest

    class Rec:
        def __init__(self):
            self.bytes, self.markers = 0, []

        def chunk(self, t, port, data):
            self.bytes += len(data)

        def marker(self, t, port, event):
            self.markers.append(event)

    logs = []
    rec = Rec()
    ingest = Ingest(StreamDecoder("csv", LiveConfig(), [], Problems()), rec, queue.Queue(), logs.append,
                    max_garbage_bytes=10_000)
    rng = np.random.default_rng(7)
    for _ in range(2000):  # 1 MB of garbage lines
        ingest.chunk("uwb", b"garbage " + rng.integers(65, 90, 500, dtype=np.uint8).tobytes() + b"\n")
    assert rec.bytes < 12_000 and ingest.unrecorded_bytes > 900_000
    assert rec.markers == ["garbage_not_recorded"]
    before = rec.bytes
    ingest.chunk("uwb", b"A1,4.25\n")  # a good line: recorded again, and parsed
    assert rec.bytes == before + 8 and ingest.q.qsize() == 1
    assert any("recording resumed" in m for m in logs)


# ---------------------------------------------------------------- soak


def _send_vel(port: int, stop: threading.Event, jumps: list[float]):
    """VEL lines at 50 Hz on UDP with the sender's clock jumping (back 100 s, on 1000 s),
    and bursts of random bytes."""
    rng = np.random.default_rng(11)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    offset, k = 0.0, 0
    while not stop.wait(0.02):
        k += 1
        if k % 300 == 0:
            offset += jumps[(k // 300) % len(jumps)]
        if k % 170 == 0:
            for _ in range(20):
                sock.sendto(rng.integers(0, 256, 64, dtype=np.uint8).tobytes(), ("127.0.0.1", port))
        sock.sendto(f"VEL,{time.monotonic() + offset:.6f},0.3,0.05\n".encode(), ("127.0.0.1", port))
    sock.close()


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_soak_live_on_the_virtual_device_with_faults(tmp_path):
    """About 4 minutes of data played at 8x: the device appears once `rosam live` says it is
    waiting for it, garbage lines, an unplug, odometry with clock jumps and garbage bursts;
    SIGHUP stops it. Every pose is finite, the TUM files and summary are written, and the
    run stays within its time bound (--duration 50, plus a bound no loaded machine needs)."""
    link = tmp_path / "uwb"
    udp = _free_udp_port()
    out_f, err_f = open(tmp_path / "live.out", "w"), open(tmp_path / "live.err", "w")
    live = subprocess.Popen(
        [sys.executable, "-m", "rosam", "live", "--port", str(link), "--format", "dwm1001",
         "--estimator", "rosam,ekf", "--odom-port", f"udp:{udp}", "--record", str(tmp_path / "run.jsonl"),
         "--duration", "50"], stdout=out_f, stderr=err_f)
    stop = threading.Event()
    sender = threading.Thread(target=_send_vel, args=(udp, stop, [-100.0, 1000.0]), daemon=True)
    sim = None
    try:
        deadline = time.monotonic() + 300
        while "waiting up to" not in (tmp_path / "live.err").read_text():  # absent at start, waited for
            assert live.poll() is None and time.monotonic() < deadline, (tmp_path / "live.err").read_text()
            time.sleep(0.05)
        t_start = time.monotonic()
        sim = subprocess.Popen(
            [sys.executable, "-m", "rosam", "sim-device", "--format", "dwm1001", "--scenario",
             "default?duration_s=240", "--speed", "8", "--link", str(link), "--wait-reader", "300",
             "--garbage", "0.1", "--outliers", "0.05", "--unplug-at", "100", "--seed", "5"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        sender.start()
        sim.communicate(timeout=600)  # its 30 s of real time, however slow the machine
        live.send_signal(signal.SIGHUP)
        t_sig = time.monotonic()
        live.wait(timeout=300)
        stop_s = time.monotonic() - t_sig
    finally:
        stop.set()
        for p in (sim, live):
            if p is not None and p.poll() is None:
                p.kill()
        out_f.close(), err_f.close()
    err = (tmp_path / "live.err").read_text()
    assert live.returncode == 0, err
    assert "Traceback" not in err
    assert "port back after a gap" in err  # the unplug
    assert "velocity interval skipped" in err  # the clock jumps, counted
    assert stop_s < 15.0  # the drain budget is 0.8 s; 5x a loaded machine's stop
    poses = [json.loads(line) for line in (tmp_path / "live.out").read_text().splitlines()]
    for name in ("rosam", "ekf"):
        mine = [p for p in poses if p["estimator"] == name]
        assert len(mine) > 500, err
        assert all(np.isfinite([p["x"], p["y"], p["theta"]]).all() for p in mine)
        assert (tmp_path / f"run.{name}.tum").stat().st_size > 0
    assert time.monotonic() - t_start < 50 + 300  # --duration 50 ends it, not the signal
