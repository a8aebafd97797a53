"""`rosam live --record` fed by a `rosam sim-device` at 8x until it has estimated the device's
last data, then SIGINT: what the tests of a recording's disk filling share (tests/test_bad_input_record.py
with a file-size limit, tests/test_full_disk.py with a real full disk)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

def live_recording(tmp_path: Path, record: Path, estimator: str = "ekf", env=None,
                   preexec_fn=None) -> tuple[subprocess.Popen, str, str]:
    """(live process after its end, its stdout, its stderr). SIGINT once live printed the pose
    of the device's last two seconds: a loaded machine estimates behind the device, so the
    test waits on that pose (a pose's t is its batch's arrival stamp, time.monotonic() as here),
    not on the device's end (bounds: 600 s for each)."""
    link = tmp_path / "uwb"
    sim = subprocess.Popen(
        [sys.executable, "-m", "rosam", "sim-device", "--format", "dwm1001", "--scenario", "default?duration_s=80",
         "--speed", "8", "--odom", "--link", str(link), "--wait-reader", "120", "--seed", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info = dict(sim.stdout.readline().strip().split(": ", 1) for _ in range(3))  # uwb:, odom:, start:
    live = subprocess.Popen(
        [sys.executable, "-m", "rosam", "live", "--port", info["uwb"], "--format", "dwm1001", "--estimator",
         estimator, "--odom-port", info["odom"], "--start-pose", info["start"], "--record", str(record),
         "--duration", "1200"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, **(env or {})), preexec_fn=preexec_fn)
    got: dict[str, list[str]] = {"out": [], "err": []}
    newest = [float("-inf")]  # the newest pose's stamp
    seen = threading.Condition()

    def read(key, f):
        for line in f:
            got[key].append(line)
            if key == "out" and line.startswith("{"):
                with seen:
                    newest[0] = max(newest[0], json.loads(line)["t"])
                    seen.notify_all()

    readers = [threading.Thread(target=read, args=(k, f), daemon=True)
               for k, f in (("out", live.stdout), ("err", live.stderr))]
    for r in readers:
        r.start()
    try:
        sim.communicate(timeout=600)  # the device's whole run, however slow the machine
        last_data = time.monotonic() - 2.0
        with seen:
            seen.wait_for(lambda: newest[0] >= last_data or live.poll() is not None, timeout=600)
        live.send_signal(signal.SIGINT)
        live.wait(timeout=300)
        for r in readers:
            r.join(timeout=60)
    finally:
        for p in (sim, live):
            if p.poll() is None:
                p.kill()
    return live, "".join(got["out"]), "".join(got["err"])


def poses(out: str) -> int:
    return sum(line.startswith("{") for line in out.splitlines())


def poses_after(out: str, recording: Path) -> int:
    """Poses stamped after the recording's last whole line: estimated with the recording stopped."""
    last = None
    for line in recording.read_text(errors="replace").splitlines():
        try:
            last = json.loads(line).get("t", last)
        except ValueError:
            pass  # the line the full disk cut
    return sum(json.loads(line)["t"] > last for line in out.splitlines() if line.startswith("{"))
