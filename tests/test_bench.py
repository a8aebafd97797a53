"""rosam bench: suites, grids, the task layer on a process pool and on a Dask LocalCluster
(identical rows), the cache, a raising task, a worker killed mid-task. Short sims only."""
from __future__ import annotations

import csv
import functools
import os
import signal
from pathlib import Path

import pytest

from rosam.bench import run_bench
from rosam.bench.suites import grid_points, load_suite, parse_set, seeds_for
from rosam.bench.task import run_task
from rosam.cli import main
from rosam.config import Config
from rosam.core.errors import ConfigError, RosamError

SHORT = ["sim:default?duration_s=20", "sim:nlos?duration_s=20"]
# Wall times, latencies and who ran it differ from run to run; everything else must not.
TIMING = {"wall_s", "realtime_factor", "refine_s", "wall_time_s", "cpu_time_s", "worker",
          "latency_ms.p50", "latency_ms.p99", "latency_ms.max",
          "stalls"}  # process() calls over run.stall_s wall seconds: a loaded machine makes more


def _suite(tmp_path: Path, sources=SHORT, extra: str = "") -> str:
    p = tmp_path / "short.toml"
    p.write_text("sources = [" + ", ".join(f'"{s}"' for s in sources) + "]\n" + extra)
    return str(p)


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_builtin_suites():
    assert load_suite("quick").sources == ["plaza2", "sim:default", "sim:nlos", "sim:dropouts"]
    std = load_suite("standard")
    assert {"plaza1", "plaza2", "sim:default", "sim:lawnmower", "sim:random"} <= set(std.sources)
    assert "sim:long" not in std.sources and std.seeds == 3


def test_standard_takes_pyfg_logs_once_the_source_is_registered(monkeypatch):
    from rosam import sources

    assert ("pyfg:goats_15" in load_suite("standard").sources) == ("pyfg" in sources.SOURCES)
    monkeypatch.setitem(sources.SOURCES, "pyfg", ("x", "y", True, "test"))
    assert {"pyfg:goats_15", "pyfg:goats_16"} <= set(load_suite("standard").sources)


def test_seeds_expand_sims_only():
    assert seeds_for("sim:nlos", 3) == [0, 1, 2]
    assert seeds_for("sim:nlos?seed=7", 3) == [None]
    assert seeds_for("plaza2", 3) == [None]


def test_set_grid():
    grid = parse_set(["ekf.gate.nis_max=5.99,9", "rosam.window.lag_s=5"])
    assert grid == {"ekf.gate.nis_max": [5.99, 9], "rosam.window.lag_s": [5]}
    points = grid_points(Config(), grid)
    assert [label for label, _ in points] == ["ekf.gate.nis_max=5.99 rosam.window.lag_s=5", "ekf.gate.nis_max=9 rosam.window.lag_s=5"]
    assert points[1][1].ekf.gate.nis_max == 9.0 and points[1][1].rosam.window.lag_s == 5.0
    with pytest.raises(ConfigError, match="ekf.nope"):
        grid_points(Config(), parse_set(["ekf.nope=1"]))
    with pytest.raises(ConfigError):
        parse_set(["gate=1"])


def test_bad_suite_is_one_line(tmp_path, capsys):
    assert main(["bench", "nosuchsuite", "--out", str(tmp_path)]) == 2
    assert "unknown suite" in capsys.readouterr().err
    p = tmp_path / "bad.toml"
    p.write_text('sources = ["sim"]\nsorces = 1\n')
    with pytest.raises(RosamError, match="sorces"):
        load_suite(str(p))


def test_processes_and_dask_give_identical_rows(tmp_path):
    suite = _suite(tmp_path)
    a, b = tmp_path / "processes", tmp_path / "dask"
    assert main(["bench", suite, "--out", str(a), "--workers", "2", "--no-progress"]) == 0
    assert main(["bench", suite, "--out", str(b), "--scheduler", "dask", "--workers", "2", "--no-progress"]) == 0
    rows_a, rows_b = _rows(a / "bench.csv"), _rows(b / "bench.csv")
    assert len(rows_a) == 6 and rows_a == rows_b
    assert all(r["ate_online_m"] and not r["error"] for r in rows_a)
    assert {r["seed"] for r in rows_a} == {"0"}
    for d in (a, b):
        assert (d / "bench.png").stat().st_size > 1000
        assert "| `sim:nlos?duration_s=20` | ekf |" in (d / "bench.md").read_text()


def test_rerun_does_only_what_is_missing(tmp_path):
    suite = _suite(tmp_path, SHORT[:1])
    first = run_bench(suite, ["ekf", "deadreckoning"], workers=1, out=tmp_path / "o")
    assert (first.ran, first.cached) == (2, 0)
    again = run_bench(suite, ["ekf", "deadreckoning"], workers=1, out=tmp_path / "o")
    assert (again.ran, again.cached) == (0, 2)
    assert [r["metrics"] for r in again.rows] == [r["metrics"] for r in first.rows]
    grid = run_bench(suite, ["ekf", "deadreckoning"], grid={"ekf.gate.nis_max": [5.99, 9.0]}, workers=1, out=tmp_path / "o")
    assert (grid.ran, grid.cached) == (1, 3)  # ekf with gate 9: the one new (stream, config) pair
    assert "Best setting of the grid" in (tmp_path / "o" / "bench.md").read_text()


def _raise_on_nlos(task):
    if "nlos" in task.spec:
        raise RuntimeError("injected failure")
    return run_task(task)


def test_a_raising_task_is_recorded_and_the_rest_complete(tmp_path):
    suite = _suite(tmp_path, SHORT + ["sim:nosuchscenario"])
    res = run_bench(suite, ["ekf"], workers=2, out=tmp_path / "o", task_fn=_raise_on_nlos)
    errors = {r["source"]: r["error"] for r in res.rows}
    assert errors["sim:default?duration_s=20"] is None
    assert "injected failure" in errors["sim:nlos?duration_s=20"]
    assert "unknown sim scenario" in errors["sim:nosuchscenario"]
    md = (tmp_path / "o" / "bench.md").read_text()
    assert "## Failures" in md and "injected failure" in md
    # a failure is not cached: the rerun tries it again
    again = run_bench(suite, ["ekf"], workers=1, out=tmp_path / "o", task_fn=_raise_on_nlos)
    assert (again.ran, again.cached, len(again.failed)) == (1, 1, 2)


def _killed_once(marker: str, task):
    """Kill this worker the first time the nlos task starts (as the OOM killer would)."""
    if "nlos" in task.spec and not os.path.exists(marker):
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return run_task(task)


def test_a_worker_killed_mid_task_is_retried(tmp_path):
    marker = tmp_path / "killed"
    suite = _suite(tmp_path, SHORT + ["sim:dropouts?duration_s=20"])
    res = run_bench(suite, ["ekf", "deadreckoning"], workers=2, out=tmp_path / "o",
                    task_fn=functools.partial(_killed_once, str(marker)))
    assert marker.exists() and res.retried >= 1
    assert len(res.rows) == 6 and not res.failed
    assert all(r["metrics"]["ate_online_m"] is not None for r in res.rows)


def test_an_existing_dask_scheduler(tmp_path):
    """--scheduler tcp://...: a scheduler started elsewhere (here in-process, worker threads)."""
    from distributed import LocalCluster

    suite = _suite(tmp_path, SHORT[:1])
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                      protocol="tcp") as cluster:
        remote = run_bench(suite, ["ekf"], scheduler=cluster.scheduler_address, out=tmp_path / "tcp")
    local = run_bench(suite, ["ekf"], workers=1, out=tmp_path / "local")
    assert remote.workers == 1 and not remote.failed and not local.failed
    assert _rows(tmp_path / "tcp" / "bench.csv") == _rows(tmp_path / "local" / "bench.csv")
