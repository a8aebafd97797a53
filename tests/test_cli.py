"""The command line end to end, as a user types it."""
import json

import pytest


def test_help_is_quick_and_lists_commands(cli):
    r = cli("--help")
    assert r.returncode == 0
    for c in ("run", "compare", "export", "sources", "live"):
        assert c in r.stdout


def test_sources_lists_builtins(cli):
    r = cli("sources")
    assert r.returncode == 0
    assert "plaza1" in r.stdout and "plaza2" in r.stdout and "log:PATH" in r.stdout


def test_bad_source_exits_2_with_one_line(cli, tmp_path):
    r = cli("run", "nosuch", "-e", "deadreckoning", "--out", tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "unknown source" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("args, match", [
    (("run", "log:/nonexistent.jsonl", "-e", "deadreckoning"), "not found"),
    (("run", "plaza2", "-e", "nosuch"), "unknown estimator"),
    (("run", "plaza2", "-e", "deadreckoning", "--config", "/nonexistent.toml"), "not found"),
])
def test_user_errors_are_one_line(cli, args, match):
    r = cli(*args)
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr


def test_run_plaza2_deadreckoning(cli, tmp_path):
    r = cli("run", "plaza2", "--estimator", "deadreckoning", "--out", tmp_path, "--no-progress")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    e = m["estimators"]["deadreckoning"]
    assert m["source"] == "plaza2"
    assert 14.0 < e["ate_final_m"] < 18.0  # about 16 m
    for key in ("ate_online_m", "ate_final_m", "ate_refined_m", "ate_unaligned_m", "anchor_rmse_m",
                "anchor_error_m", "range_residual_mean_m", "range_residual_std_m", "endpoint_error_m",
                "ranges_used", "ranges_rejected", "latency_ms", "wall_s", "realtime_factor", "refine_s"):
        assert key in e
    assert set(e["latency_ms"]) == {"p50", "p99", "max"}
    lines = (tmp_path / "trajectory_deadreckoning.tum").read_text().splitlines()
    assert len(lines) == 4091 and len(lines[0].split()) == 8
    assert "run" in json.loads((tmp_path / "config.json").read_text())
    assert "ATE final" in r.stdout


def test_export_then_run_log_gives_the_same_figures(cli, tmp_path):
    pytest.importorskip("rosam.sources.sim")
    log = tmp_path / "sim.jsonl"
    assert cli("export", "sim", "--out", log).returncode == 0
    a, b = tmp_path / "a", tmp_path / "b"
    ra = cli("run", "sim", "-e", "deadreckoning", "--out", a, "--no-progress")
    rb = cli("run", f"log:{log}", "-e", "deadreckoning", "--out", b, "--no-progress")
    assert ra.returncode == 0 and rb.returncode == 0, ra.stderr + rb.stderr
    ma = json.loads((a / "metrics.json").read_text())["estimators"]
    mb = json.loads((b / "metrics.json").read_text())["estimators"]
    for m in (ma, mb):
        for e in m.values():
            for k in ("wall_s", "realtime_factor", "latency_ms"):
                e.pop(k)
    assert ma == mb
    assert (a / "trajectory_deadreckoning.tum").read_text() == (b / "trajectory_deadreckoning.tum").read_text()


def test_malformed_log_line_is_reported_with_results_kept(cli, tmp_path):
    log = tmp_path / "p.jsonl"
    assert cli("export", "plaza2", "--out", log).returncode == 0
    lines = log.read_text().splitlines(keepends=True)
    lines.insert(100, "{broken\n")
    log.write_text("".join(lines))
    r = cli("run", f"log:{log}", "-e", "deadreckoning", "--out", tmp_path / "o", "--no-progress")
    assert r.returncode == 2
    assert f"{log}:101" in r.stderr and "malformed line" in r.stderr and "Traceback" not in r.stderr
    assert (tmp_path / "o" / "metrics.json").exists()
