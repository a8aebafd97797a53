"""Issue 25, `rosam live --record` onto a disk that fills (a file-size limit stands in for the
full disk: writes past it fail with EFBIG as they would with ENOSPC): live says so at once,
keeps estimating, and on SIGINT writes its trajectories and exits 2; a recording that cannot
be started is one line at start. Live TUM files replace a planted symlink, never follow it."""
from __future__ import annotations

import resource

import numpy as np

from live_record import live_recording, poses_after
from rosam.core.trajectory import Trajectory
from rosam.live.recording import RecordingWriter
from rosam.live.config import LiveConfig

LIMIT = 150_000  # bytes any file of the live process may grow to


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def test_a_recording_that_fills_its_disk_stops_and_live_goes_on(tmp_path):
    live, out, err = live_recording(tmp_path, tmp_path / "run.jsonl", preexec_fn=_limit_file_size)
    assert "Traceback" not in err, err
    assert live.returncode == 2, err
    lines = err.splitlines()
    stopped = [i for i, m in enumerate(lines) if "recording" in m and "stopped after" in m]
    assert len(stopped) == 1, err
    assert (tmp_path / "run.jsonl").stat().st_size <= LIMIT
    # estimation went on past the recording's end
    assert poses_after(out, tmp_path / "run.jsonl") >= 20, err
    tum = tmp_path / "run.ekf.tum"
    assert tum.stat().st_size > 0 and "trajectory written to" in err


def test_a_recording_that_cannot_take_its_header_is_one_error_at_start():
    import pytest

    from rosam.core.errors import RosamError

    with pytest.raises(RosamError, match="cannot write recording /dev/full: No space left on device"):
        RecordingWriter("/dev/full", "csv", False, LiveConfig())


def test_live_tum_files_replace_a_planted_symlink(tmp_path):
    from rosam.live.loop import write_tum_somewhere

    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    tum = tmp_path / "rosam-live.ekf.tum"
    tum.symlink_to(victim)
    path = write_tum_somewhere(tum, Trajectory(np.array([0.0, 1.0]), np.zeros((2, 3))), print)
    assert path == tum and not tum.is_symlink() and tum.read_text().count("\n") == 2
    assert victim.read_text() == "keep me\n"
