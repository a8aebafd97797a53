"""A long soak of `rosam live` (rosam and ekf) on the virtual device, with faults, reporting the
live process's resident memory (RSS) every minute. Faults: the device unplugged in every
segment and gone between segments (a new `rosam sim-device` on the same link), garbage lines
and range outliers, odometry on UDP whose sender's clock jumps back 100 s and on 1000 s, random
bytes on the odometry port, and the recording's disk filling (a file-size limit on the live
process: its recording stops part-way, estimation goes on). At the end: RSS after warm-up,
its growth and slope, and whether it stayed within the bound (5 MB by default).

    python scripts/soak_live.py [--minutes 30] [--every 60] [--warmup 5] [--bound-mb 5]
"""
from __future__ import annotations

import argparse
import os
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]


def rosam(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "rosam", *map(str, args)], env=env, **kw)


def send_vel(port: int, stop: threading.Event) -> None:
    """VEL lines at 50 Hz, the sender's clock jumping every 6 s, bursts of random bytes."""
    rng = np.random.default_rng(11)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    offset, k = 0.0, 0
    while not stop.wait(0.02):
        k += 1
        if k % 300 == 0:
            offset += (-100.0, 1000.0)[(k // 300) % 2]
        if k % 170 == 0:
            for _ in range(20):
                sock.sendto(rng.integers(0, 256, 64, dtype=np.uint8).tobytes(), ("127.0.0.1", port))
        sock.sendto(f"VEL,{time.monotonic() + offset:.6f},0.3,0.05\n".encode(), ("127.0.0.1", port))
    sock.close()


def devices(link: Path, stop: threading.Event, segment_s: float) -> None:
    """One sim-device after another on ``link``, each unplugged half-way; between two the
    link is gone for a moment (the device went away)."""
    seed = 0
    while not stop.is_set():
        seed += 1
        dev = rosam("sim-device", "--format", "dwm1001", "--scenario", f"default?duration_s={segment_s:g}",
                    "--link", link, "--garbage", "0.05", "--outliers", "0.05", "--unplug-at", segment_s / 2,
                    "--seed", seed, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while dev.poll() is None and not stop.wait(0.5):
            pass
        if dev.poll() is None:
            dev.terminate()
            dev.wait(timeout=30)
        stop.wait(2.0)


class Lag:
    """How far behind the device live's poses are: a pose's stamp is its batch's arrival
    (time.monotonic() in live), so now minus the newest stamp is the backlog's age, which a
    busy machine makes grow (the queue of batches not yet estimated holds that memory)."""

    def __init__(self):
        self.worst = 0.0
        self.poses = 0

    def read(self, stdout) -> None:
        for line in stdout:
            if line.startswith(b"{"):
                try:
                    t = float(line.split(b'"t": ', 1)[1].split(b",", 1)[0])
                except (IndexError, ValueError):
                    continue
                self.poses += 1
                self.worst = max(self.worst, time.monotonic() - t)

    def summary(self) -> str:
        worst, self.worst = self.worst, 0.0
        return f"poses {self.poses}, worst lag {worst:.1f} s"


def anon_file(pid: int) -> str:
    """RSS split into anonymous (heap) and file-backed pages, from /proc."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return "-"
    kb = {k: int(v.split()[0]) for k, v in (line.split(":", 1) for line in status.splitlines())
          if k in ("RssAnon", "RssFile")}
    return f"anon {kb.get('RssAnon', 0) / 1e3:.1f} MB, file {kb.get('RssFile', 0) / 1e3:.1f} MB"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--every", type=float, default=60.0, help="seconds between RSS samples (default 60)")
    ap.add_argument("--warmup", type=float, default=5.0, help="minutes left out of the growth figure")
    ap.add_argument("--bound-mb", type=float, default=5.0)
    ap.add_argument("--segment", type=float, default=240.0, help="seconds per device before it goes away")
    ap.add_argument("--record-limit-mb", type=float, default=8.0,
                    help="file-size limit of the live process: its recording stops there (the full disk)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="rosam-soak-"))
    link, udp = tmp / "uwb", free_udp_port()
    limit = int(args.record_limit_mb * 1e6)

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    stop = threading.Event()
    threading.Thread(target=devices, args=(link, stop, args.segment), daemon=True).start()
    threading.Thread(target=send_vel, args=(udp, stop), daemon=True).start()
    err_path = tmp / "live.err"
    with open(err_path, "w") as err:
        live = rosam("live", "--port", link, "--format", "dwm1001", "--estimator", "rosam,ekf",
                     "--odom-port", f"udp:{udp}", "--record", tmp / "run.jsonl", "--tum-dir", tmp,
                     stdout=subprocess.PIPE, stderr=err, preexec_fn=limited)
    proc = psutil.Process(live.pid)
    lag = Lag()
    threading.Thread(target=lag.read, args=(live.stdout,), daemon=True).start()
    samples: list[tuple[float, float]] = []
    t0 = time.monotonic()
    print(f"soak: {args.minutes:g} min of rosam live with faults, RSS every {args.every:g} s; files in {tmp}",
          flush=True)
    try:
        while (elapsed := time.monotonic() - t0) < args.minutes * 60 and live.poll() is None:
            time.sleep(min(args.every, args.minutes * 60 - elapsed))
            rss = proc.memory_info().rss / 1e6
            samples.append((time.monotonic() - t0, rss))
            print(f"soak: {samples[-1][0] / 60:5.1f} min  RSS {rss:7.1f} MB  ({anon_file(live.pid)}; "
                  f"{lag.summary()}; load {os.getloadavg()[0]:.1f})", flush=True)
    finally:
        stop.set()
        if live.poll() is None:
            live.send_signal(signal.SIGINT)
            try:
                live.wait(timeout=120)
            except subprocess.TimeoutExpired:
                live.kill()
    log = err_path.read_text()
    faults = {w: log.count(w) for w in ("port lost", "port back after a gap", "velocity interval skipped",
                                        "recording", "Traceback")}
    print(f"soak: live exit {live.returncode}; in its log: {faults}")
    after = [(t, r) for t, r in samples if t >= args.warmup * 60]
    if len(after) < 2:
        print("soak: too short to measure growth after the warm-up")
        return 1
    t, r = np.array(after).T
    slope = np.polyfit(t, r, 1)[0] * 1e3  # kB/s
    growth = r.max() - r.min()
    ok = growth <= args.bound_mb and not faults["Traceback"]
    print(f"soak: after {args.warmup:g} min warm-up RSS {r.min():.1f}..{r.max():.1f} MB, growth {growth:.2f} MB, "
          f"slope {slope:.2f} kB/s: {'within' if ok else 'OVER'} {args.bound_mb:g} MB")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
