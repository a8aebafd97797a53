"""Issue 25, stamps and streams: one bad stamp costs one event (a log event at t = 1e9 mid-file,
one at the start, a bag header stamp at 1e9 s), a real gap still passes, and a log read from a
pipe or a FIFO loses nothing (a FIFO without a writer says so while it waits)."""
from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from pathlib import Path

import pytest

from cli_helpers import run_quiet as run
from rosam.cli import main as cli_main
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import Problems
from rosam.core.stream import checked_events

SIM = "sim?duration_s=20"


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("log") / "sim.jsonl"
    assert cli_main(["export", SIM, "--out", str(p)]) == 0
    return p


def odo(t):
    return OdometryEvent(t, 0.1, 0.0, 0.0)


def times(events):
    p = Problems()
    return [e.t for e in checked_events([odo(t) for t in events], p)], p


@pytest.mark.parametrize("where", [300, 1, 1800])
def test_one_log_event_at_1e9_costs_that_event(capsys, sim_log, tmp_path, where):
    lines = sim_log.read_text().splitlines()
    rec = json.loads(lines[where])
    rec["t"] = 1e9
    lines[where] = json.dumps(rec)
    log = tmp_path / "jump.jsonl"
    log.write_text("\n".join(lines) + "\n")
    rc, out, err = run(capsys, "run", f"log:{log}", "-e", "ekf", "--out", tmp_path / "o")
    assert rc == 0, err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["events"] == 1800 and m["input_problems"] == {"time jump": 1}, m["input_problems"]
    assert m["duration_s"] == pytest.approx(20.0, abs=0.01) and "input.max_time_jump_s" in err


def test_the_guard_keeps_real_gaps_and_drops_small_steps_back():
    kept, p = times([0, 1, 2, 100, 101, 102])  # a real gap
    assert kept == [0, 1, 2, 100, 101, 102] and not p
    assert times([5])[0] == [5]
    kept, p = times([0, 1, 2, 1e9, 3, 4])
    assert kept == [0, 1, 2, 3, 4] and p.as_dict() == {"time jump": 1}
    kept, p = times([0, 1, 2, 1e9, 1e9 + 1, 3, 4])  # a short burst of bad stamps
    assert kept == [0, 1, 2, 3, 4] and p.as_dict() == {"time jump": 2}
    kept, p = times([0, 1, 2, 1.5, 3])  # a small step back: that event goes, as before
    assert kept == [0, 1, 2, 3] and p.as_dict() == {"time going backwards": 1}
    kept, p = times([1e9, 0, 1, 2])  # the first event itself
    assert kept == [0, 1, 2] and p.as_dict() == {"time jump": 1}
    kept, p = times([0, 1, 2, 1e9])  # the last: nothing agrees with it
    assert kept == [0, 1, 2] and p.as_dict() == {"time jump": 1}
    assert times([0, 1, 2, 100, 101])[0] == [0, 1, 2, 100, 101]


def test_a_long_burst_after_a_jump_is_taken_as_the_new_time():
    kept, p = times([0, 1] + [1000 + i for i in range(40)] + [2, 3])
    assert kept == [0, 1] + [1000 + i for i in range(40)] and p.as_dict() == {"time going backwards": 2}


def test_a_bag_header_stamp_at_1e9_is_dropped(tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    from test_bag import _odometry, _range

    from rosam.config import load_config
    from rosam.sources import open_source

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bag"
    with Writer(path, version=8) as w:
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cr = w.add_connection("/ranges", "sensor_msgs/msg/Range", typestore=ts)
        for i in range(50):
            t = 100.0 + 0.1 * i
            w.write(co, int(t * 1e9), ts.serialize_cdr(_odometry(ts, t, 0.1 * i, 0.0, 0.0), co.msgtype))
            stamp = 1e9 if i == 20 else t + 0.05
            w.write(cr, int((t + 0.05) * 1e9), ts.serialize_cdr(_range(ts, stamp, "0", 3.0), cr.msgtype))
    src = open_source(f"bag:{path}", load_config())
    events = list(src)
    assert src.problems.as_dict() == {"bad header stamp": 1}
    assert sum(isinstance(e, RangeEvent) for e in events) == 49
    assert events[-1].t - events[0].t < 6.0


def test_a_log_through_a_pipe_loses_nothing(sim_log, tmp_path):
    p = subprocess.run(["bash", "-c", f'"{sys.executable}" -m rosam run log:<(cat {sim_log}) -e deadreckoning '
                        f'--out {tmp_path / "o"} --no-progress'], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["events"] == 1801


def test_a_fifo_without_a_writer_says_it_waits_then_reads_all(sim_log, tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    proc = subprocess.Popen([sys.executable, "-m", "rosam", "run", f"log:{fifo}", "-e", "deadreckoning",
                             "--out", str(tmp_path / "o"), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # waits on the line itself, with a bound no loaded machine needs
        ready, _, _ = select.select([proc.stderr], [], [], 300)
        line = proc.stderr.readline() if ready else ""
        assert "waiting for a writer on FIFO" in line, line
        with open(fifo, "w") as f:
            f.write(sim_log.read_text())
        _, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["events"] == 1801
