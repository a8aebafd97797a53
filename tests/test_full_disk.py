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
import subprocess
import sys
from pathlib import Path

import pytest

from cli_helpers import one_line_error
from cli_helpers import run_quiet as run
from live_record import live_recording, poses_after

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


def test_bag_out_on_a_full_disk_never_starts(capsys, tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk)
        rc, out, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", tmp_path / "out",
                           "--bag-out", disk / "run.mcap")
        one_line_error(rc, err, "No space left on device", str(disk / "run.mcap"), "nothing was run")
        assert "standard output" not in err and out == ""
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]  # no half bag, no staging
        assert not (tmp_path / "out").exists()


def test_bag_out_on_a_disk_that_fills_drops_the_bag_and_writes_the_results(capsys, tmp_path):
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk, leave=8192)  # room for the start of the bag, not for 30 s of messages
        rc, _, err = run(capsys, "run", "sim?duration_s=30", "-e", "deadreckoning", "--out", tmp_path / "out",
                         "--bag-out", disk / "run.mcap")
        one_line_error(rc, err, "No space left on device", str(disk / "run.mcap"), "the bag was dropped",
                       str(tmp_path / "out"))
        assert "standard output" not in err
        assert json.loads((tmp_path / "out" / "metrics.json").read_text())["estimators"]
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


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


def test_live_record_onto_a_disk_that_fills(tmp_path):
    (tmp_path / "spare").mkdir()
    with small_disk(tmp_path / "disk", "64k") as disk:
        live, out, err = live_recording(tmp_path, disk / "run.jsonl",
                                        env={"TMPDIR": str(tmp_path / "spare")})  # where TUM files go then
        assert "Traceback" not in err, err
        assert live.returncode == 2, err
        assert [m for m in err.splitlines() if "stopped after" in m and "No space left on device" in m], err
        # estimation went on past the recording, and the trajectory is written where there was room
        assert poses_after(out, disk / "run.jsonl") >= 20, err
        assert f"cannot write {disk / 'run.ekf.tum'}: No space left on device" in err
        spare = tmp_path / "spare" / "run.ekf.tum"
        assert f"trajectory written to {spare}" in err and spare.stat().st_size > 0
        # what the recording holds is read back, its cut last line counted, never a traceback
        p = subprocess.run([sys.executable, "-m", "rosam", "run", f"log:{disk / 'run.jsonl'}", "-e", "ekf",
                            "--out", str(tmp_path / "replay"), "--no-progress"],
                           capture_output=True, text=True, timeout=600)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert (tmp_path / "replay" / "metrics.json").is_file()


def test_bench_on_a_disk_that_fills_names_the_file_and_keeps_its_cache(capsys, tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text('sources = ["sim:default?duration_s=5"]\nestimators = ["deadreckoning", "ekf"]\n')
    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk, leave=12288)  # the cache's rows and bench.csv fit, the plot does not
        rc, out, err = run(capsys, "bench", suite, "--out", disk / "b", "--workers", "1")
        one_line_error(rc, err, "No space left on device", str(disk / "b"), "rerun")
        assert "standard output" not in err
        left = sorted(p.name for p in (disk / "b").iterdir())
        assert not [n for n in left if n.startswith(".")], left  # no half file
        (disk / "filler").unlink()  # room again: the rerun writes the results from the cache
        rc, out, err = run(capsys, "bench", suite, "--out", disk / "b", "--workers", "1")
        assert rc == 0 and "2 cached, 0 run" in out, (out, err)
        assert {"bench.csv", "bench.md", "bench.png"} <= {p.name for p in (disk / "b").iterdir()}


def test_batches_left_at_the_stop_are_not_said_to_be_in_a_recording_that_stopped():
    import queue

    from rosam.live.loop import _drain

    q: queue.Queue = queue.Queue()
    for k in range(3):
        q.put(k)
    said: list[str] = []
    bank = type("Bank", (), {"estimators": None, "settle": lambda self, budget_s, log: None})()
    decoder = type("Decoder", (), {"anchors_at_start": None})()  # not started: nothing can be estimated
    _drain(q, bank, decoder, said.append, "the recording had stopped before them")
    assert said == ["stopped with 3 received batch(es) not estimated (the recording had stopped before them)"]


def test_a_bench_or_tune_file_on_a_full_disk_names_itself_and_leaves_no_half_file(tmp_path):
    from rosam.bench.report import written

    with small_disk(tmp_path / "disk", "64k") as disk:
        fill(disk, leave=4096)
        with pytest.raises(OSError) as e:
            written(disk / "tune.md", lambda tmp: tmp.write_text("x" * 100_000))
        assert e.value.filename == str(disk / "tune.md") and "No space left" in e.value.strerror
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]
