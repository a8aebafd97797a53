"""Issue 25, where results go: a dangling or folder symlink as --out, a full disk, stdout on
/dev/full, and what SIGKILL leaves beside a results folder. Exit 0 or 2, one line, the old
results kept or the new ones in place, nothing hidden left behind."""
from __future__ import annotations

import errno
import json
import subprocess
import sys

import pytest

from cli_helpers import one_line_error
from cli_helpers import run_quiet as run

SIM = "sim?duration_s=5"


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_out_a_dangling_symlink_is_refused_before_the_run(capsys, tmp_path):
    (tmp_path / "out").symlink_to(tmp_path / "missing")
    rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", tmp_path / "out")
    one_line_error(rc, err, "symlink", "does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_out_a_symlink_to_a_folder_keeps_the_link_and_leaves_nothing_hidden(capsys, tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "out").symlink_to("real")
    for _ in range(2):  # the second run replaces the first's results
        rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", tmp_path / "out")
        assert rc == 0, err
    assert (tmp_path / "out").is_symlink()
    assert (tmp_path / "real" / "metrics.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "real"]


def test_a_full_disk_at_the_end_is_one_line_and_keeps_the_old_results(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    rc, _, _ = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out)
    before = (out / "metrics.json").read_text()

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("rosam.results.write_json", full)
    rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out)
    one_line_error(rc, err, "No space left on device", "earlier results")
    assert (out / "metrics.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_stdout_on_dev_full_is_one_line_and_the_results_are_written(tmp_path):
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "rosam", "run", SIM, "-e", "deadreckoning", "--out",
                            str(tmp_path / "o"), "--no-progress"], stdout=full, stderr=subprocess.PIPE,
                           text=True, timeout=600)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines() == ["rosam: error: cannot write to standard output: No space left on device"]
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["events"] > 0


def test_what_a_killed_run_left_is_recovered_or_removed(capsys, tmp_path):
    out = tmp_path / "out"
    pid = dead_pid()
    # killed between the final renames: the old results moved aside, the new staged, no out
    moved = tmp_path / f".out.old-{pid}"
    moved.mkdir()
    (moved / "metrics.json").write_text("{}\n")
    (tmp_path / f".out.{pid}.abcd.tmp").mkdir()
    keep = tmp_path / f".out.{1}.live.tmp"  # pid 1 is alive: a running writer's, left alone
    keep.mkdir()
    rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out)
    assert rc == 0, err
    assert "recovered the results a killed run had moved aside" in err and "removed" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == [keep.name, "out"]
    assert json.loads((out / "metrics.json").read_text())["events"] > 0


def test_moved_aside_results_are_removed_when_the_new_ones_are_in_place(capsys, tmp_path):
    out = tmp_path / "out"
    rc, _, _ = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out)
    moved = tmp_path / f".out.old-{dead_pid()}"
    moved.mkdir()
    rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out)
    assert rc == 0 and not moved.exists(), err
