"""Issue 25, `rosam live --viewer web` on the machine: a web port taken by another program is
one error line at start (the URL printed served the other program's page), and the rerun file
server does not outlive a SIGKILLed `rosam live`. Waits are on the thing itself (a line, a
process's end), with bounds no loaded machine reaches."""
from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

psutil = pytest.importorskip("psutil")
pytest.importorskip("rerun")

BOUND_S = 300


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rosam(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    return subprocess.Popen([sys.executable, "-m", "rosam", *args], env=env, text=True, **kw)


def _device():
    dev = _rosam("sim-device", "--format", "dwm1001", "--scenario", "default?duration_s=600", "--odom",
                 "--wait-reader", str(BOUND_S), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    return dev, dict(dev.stdout.readline().strip().split(": ", 1) for _ in range(3))


def _live(tmp_path, ports, web_port):
    cfg = tmp_path / "live.toml"
    cfg.write_text(f"[live]\nviewer_grpc_port = {free_port()}\nviewer_web_port = {web_port}\n")
    return _rosam("live", "--port", ports["uwb"], "--format", "dwm1001", "--odom-port", ports["odom"],
                  "--estimator", "ekf", "--viewer", "web", "--config", str(cfg), "--tum-dir", str(tmp_path),
                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _line_with(proc, word: str) -> str:
    seen = []
    while True:
        ready, _, _ = select.select([proc.stderr], [], [], BOUND_S)
        line = proc.stderr.readline() if ready else ""
        seen.append(line)
        if not line or word in line:
            return "".join(seen)


def test_a_taken_web_port_is_one_error_not_a_wrong_url(tmp_path):
    other = socket.socket()
    other.bind(("127.0.0.1", 0))
    other.listen()
    dev, ports = _device()
    live = _live(tmp_path, ports, other.getsockname()[1])
    try:
        _, err = live.communicate(timeout=BOUND_S)
    finally:
        for p in (live, dev):
            if p.poll() is None:
                p.kill()
        other.close()
    assert live.returncode == 2 and "Traceback" not in err, err
    assert "web viewer at" not in err
    errors = [line for line in err.splitlines() if line.startswith("rosam: error:")]
    assert len(errors) == 1 and "in use by another program" in errors[0] and "viewer_web_port" in errors[0], err


def test_the_file_server_ends_with_a_killed_rosam_live(tmp_path):
    dev, ports = _device()
    live = _live(tmp_path, ports, free_port())
    children = []
    try:
        seen = _line_with(live, "web viewer at")
        assert "web viewer at" in seen, seen
        children = [c for c in psutil.Process(live.pid).children(recursive=True) if "rerun" in " ".join(c.cmdline())]
        assert children, "no rerun file server found"
        live.send_signal(signal.SIGKILL)
        live.wait(timeout=BOUND_S)
        _, alive = psutil.wait_procs(children, timeout=BOUND_S)
    finally:
        for p in (live, dev):
            if p.poll() is None:
                p.kill()
        for c in children:
            if c.is_running():
                c.kill()
    assert not alive, alive
