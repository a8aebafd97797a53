"""Issue 25, a real full disk (not an injected error): a small tmpfs mounted for the test, then
`rosam run --out`, `--bag-out`, `rosam bench --out`, stdout and `rosam live --record` onto it.
Each ends with exit 0 or 2, one clear line naming what could not be written, and the results
written where there is room (earlier results kept), or the run never started. Mounting needs
root (CAP_SYS_ADMIN): without it these tests are skipped, saying so."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from cli_helpers import one_line_error
from cli_helpers import run_quiet as run

SIM = "sim?duration_s=5"


@contextlib.contextmanager
def small_disk(where: Path, size: str):
    """A tmpfs of ``size`` (mount's syntax: 64k) mounted on ``where`` for the block's length."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs for a real full disk needs root")
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("mount/umount (util-linux) not installed")
    where.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(where)],
                       capture_output=True, text=True)
    if p.returncode != 0:  # root without CAP_SYS_ADMIN, as in an unprivileged container
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip() or p.returncode}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def free_bytes(path: Path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def fill(disk: Path, leave: int = 0) -> Path:
    """Fill ``disk`` but ``leave`` bytes (to the block) with one file."""
    filler = disk / "filler"
    with open(filler, "wb") as f:
        try:
            f.write(b"\0" * max(free_bytes(disk) - leave, 0))
            f.flush()
        except OSError:
            pass
    return filler


def test_run_out_on_a_disk_that_fills_keeps_the_earlier_results(capsys, tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        out = disk / "out"
        rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out)
        assert rc == 0, err
        before = {p.name: p.read_bytes() for p in out.iterdir()}
        fill(disk, leave=8192)  # room for the run's first files, not all of them
        free = free_bytes(disk)
        rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning,ekf", "--out", out)
        one_line_error(rc, err, "No space left on device", "earlier results")
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "out"]  # no staging folder left
        assert free_bytes(disk) == free  # and none of its space kept


def test_run_out_on_a_full_disk_never_starts(capsys, tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk)
        rc, out, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", disk / "out")
        one_line_error(rc, err, "No space left on device", str(disk / "out"))
        assert "earlier results" not in err  # there were none: the message must not say so
        assert out == ""  # refused before the run, not after it
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_bag_out_on_a_full_disk_is_one_line_and_the_results_are_written(capsys, tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk, leave=4096)
        rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", tmp_path / "out",
                         "--bag-out", disk / "run.mcap")
        one_line_error(rc, err, "No space left on device", str(disk / "run.mcap"))
        assert "standard output" not in err
        assert json.loads((tmp_path / "out" / "metrics.json").read_text())["estimators"]
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]  # no half bag, no staging


def test_stdout_on_a_full_disk_is_one_line_and_the_results_are_written(tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk)
        with open(disk / "stdout.txt", "w") as stdout:
            p = subprocess.run([sys.executable, "-m", "rosam", "run", SIM, "-e", "deadreckoning", "--out",
                                str(tmp_path / "o"), "--no-progress"], stdout=stdout, stderr=subprocess.PIPE,
                               text=True, timeout=600)
    one_line_error(p.returncode, p.stderr, "cannot write to standard output", "No space left on device")
    assert (tmp_path / "o" / "metrics.json").is_file()


def test_bench_out_on_a_full_disk_names_the_file_not_stdout(capsys, tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text('sources = ["sim:default?duration_s=5"]\nestimators = ["deadreckoning"]\n')
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk)
        rc, _, err = run(capsys, "bench", suite, "--out", disk / "b", "--workers", "1")
        one_line_error(rc, err, "No space left on device", str(disk / "b"))
        assert "standard output" not in err
        left = sorted(p.name for p in (disk / "b").iterdir()) if (disk / "b").exists() else []
        assert all(os.path.getsize(disk / "b" / n) == 0 or n == "cache.jsonl" for n in left), left


def _live_onto(disk: Path, tmp_path: Path) -> tuple[subprocess.Popen, dict]:
    """`rosam live --record` onto ``disk`` fed by a sim-device run at 8x, to its end, then SIGINT."""
    env = dict(os.environ, TMPDIR=str(tmp_path / "spare"))  # where TUM files go when their disk is full
    (tmp_path / "spare").mkdir()
    link = tmp_path / "uwb"
    sim = subprocess.Popen(
        [sys.executable, "-m", "rosam", "sim-device", "--format", "dwm1001", "--scenario", "default?duration_s=80",
         "--speed", "8", "--odom", "--link", str(link), "--wait-reader", "120", "--seed", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info = dict(sim.stdout.readline().strip().split(": ", 1) for _ in range(3))  # uwb:, odom:, start:
    live = subprocess.Popen(
        [sys.executable, "-m", "rosam", "live", "--port", info["uwb"], "--format", "dwm1001", "--estimator", "ekf",
         "--odom-port", info["odom"], "--start-pose", info["start"], "--record", str(disk / "run.jsonl"),
         "--duration", "600"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    got: dict[str, str] = {}
    readers = [threading.Thread(target=lambda k=k, f=f: got.__setitem__(k, f.read()), daemon=True)
               for k, f in (("out", live.stdout), ("err", live.stderr))]
    for r in readers:
        r.start()
    try:
        sim.communicate(timeout=600)  # the device's whole run, however slow the machine
        live.send_signal(signal.SIGINT)
        live.wait(timeout=300)
        for r in readers:
            r.join(timeout=60)
    finally:
        for p in (sim, live):
            if p.poll() is None:
                p.kill()
    return live, got


def test_live_record_onto_a_disk_that_fills(tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        live, got = _live_onto(disk, tmp_path)
        err, out = got["err"], got["out"]
        assert "Traceback" not in err, err
        assert live.returncode == 2, err
        assert [m for m in err.splitlines() if "stopped after" in m and "No space left on device" in m], err
        # estimation went on to the device's end, and the trajectory is written where there was room
        assert len([line for line in out.splitlines() if line.startswith("{")]) > 300, err
        assert f"cannot write {disk / 'run.ekf.tum'}: No space left on device" in err
        spare = tmp_path / "spare" / "run.ekf.tum"
        assert f"trajectory written to {spare}" in err and spare.stat().st_size > 0
        # what the recording holds is read back, its cut last line counted, never a traceback
        p = subprocess.run([sys.executable, "-m", "rosam", "run", f"log:{disk / 'run.jsonl'}", "-e", "ekf",
                            "--out", str(tmp_path / "replay"), "--no-progress"],
                           capture_output=True, text=True, timeout=600)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert (tmp_path / "replay" / "metrics.json").is_file()
