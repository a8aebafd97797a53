"""scripts/bench_speed.py (issue 26's table in one run) works: its quick mode runs every case
on a few seconds of data and writes figures of the right shape. Never a timing."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = ["start-up, 16 anchors", "64 known anchors", "range-only sim:dwm1001", "range-only sim:noodom",
         "range-only sim:rangeonly", "live DWM1001 stand-in", "live 16-anchor start-up", "whole vs GTSAM example",
         "EKF estimate(), 64 anchors"]


def test_quick_run_measures_every_case_of_the_table(tmp_path):
    out = tmp_path / "speed.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_speed.py"), "--quick", "--json", str(out)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    d = json.loads(out.read_text())
    assert d["quick"] is True and d["repeat"] == 1
    assert "load average" in d["load_before"] and "load average" in d["load_after"]
    rows = d["rows"]
    for case in CASES:
        assert any(case in r["case"] for r in rows), case
    for r in rows:
        assert set(r) == {"case", "figure", "value", "target", "met", "detail"}
        assert r["value"] is None or (isinstance(r["value"], (int, float)) and math.isfinite(r["value"])), r
        assert r["met"] in (True, False, None) and isinstance(r["target"], str)
        assert (r["met"] is None) == (r["target"] == "-"), r  # a target is judged, a figure without one is not
    live = [r for r in rows if r["case"] == "live DWM1001 stand-in"]
    assert {r["figure"] for r in live} >= {"rosam line-to-pose p99 (ms)", "ekf line-to-pose p99 (ms)", "rosam p99 / ekf p99"}
    assert all(r["value"] is not None for r in live)
    table = [line for line in p.stdout.splitlines() if line.startswith("|")]
    assert table[0] == "| case | figure | measured | target | met |" and len(table) == 2 + len(rows)
