"""Issue 12: bad logs, bad configs and bad folders, as a new user would meet them. Each case
gives exit 0 or 2, no traceback, a message naming the problem, and keeps what was written."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from cli_helpers import metrics, one_line_error, run
from rosam.cli import main as cli_main

SIM = "sim?duration_s=20"


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("log") / "sim.jsonl"
    assert cli_main(["export", SIM, "--out", str(p)]) == 0
    return p


def edited_log(src: Path, dst: Path, edit) -> Path:
    """A copy of a log with ``edit(index, record) -> record or list of records`` applied."""
    lines = src.read_text().splitlines()
    out = [lines[0]]
    for i, line in enumerate(lines[1:]):
        rec = edit(i, json.loads(line))
        out += [json.dumps(r) for r in (rec if isinstance(rec, list) else [rec])]
    dst.write_text("\n".join(out) + "\n")
    return dst


# ---------------------------------------------------------------- values in a log


@pytest.mark.parametrize("value, kind", [(1e300, "implausible range"), (1e6, "implausible range")])
def test_implausible_range_is_dropped_and_counted_and_metrics_written(capsys, sim_log, tmp_path, value, kind):
    edited = []

    def edit(i, r):
        if r["type"] == "range" and 500 <= i < 510:
            r["range"] = value
            edited.append(i)
        return r

    log = edited_log(sim_log, tmp_path / "big.jsonl", edit)
    rc, out, err = run(capsys, "run", f"log:{log}", "-e", "rosam,ekf", "--out", tmp_path / "o", "--no-progress")
    assert rc == 0, err
    assert kind in err and "input.max_range_m" in err
    m = metrics(tmp_path / "o")
    assert m["input_problems"] == {kind: len(edited)}
    for e in m["estimators"].values():
        assert e["ate_final_m"] < 0.1 and e["ranges_used"] > 500
    assert "ATE final" in out


def test_implausible_heading_change_is_dropped(capsys, sim_log, tmp_path):
    def edit(i, r):
        if r["type"] == "odom" and 300 <= i < 310:
            r["dtheta" if "dtheta" in r else "dheading"] = 1e9
        return r

    log = edited_log(sim_log, tmp_path / "turn.jsonl", edit)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "deadreckoning", "--out", tmp_path / "o", "--no-progress")
    assert rc == 0 and "implausible odometry" in err and "1e+09" in err
    assert metrics(tmp_path / "o")["estimators"]["deadreckoning"]["ate_final_m"] < 0.2


@pytest.mark.parametrize("field, value, words", [
    ("range", "4.2", "range must be a number, got '4.2'"),
    ("range", True, "range must be a number, got True"),
    ("anchor", "", "anchor id must be a non-empty string"),
    ("t", None, "t must be a number"),
])
def test_wrongly_typed_values_are_malformed_lines(capsys, sim_log, tmp_path, field, value, words):
    def edit(i, r):
        if r["type"] == "range" and i == 200:
            r[field] = value
        return r

    log = edited_log(sim_log, tmp_path / "typed.jsonl", edit)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "deadreckoning", "--out", tmp_path / "o", "--no-progress")
    assert rc == 2 and "malformed line" in err and words in err and f"{log}:" in err
    assert metrics(tmp_path / "o")["input_problems"] == {"malformed line": 1}  # results kept


def test_every_event_duplicated_is_warned_dropped_and_counted(capsys, sim_log, tmp_path):
    log = edited_log(sim_log, tmp_path / "dup.jsonl", lambda i, r: [r, r])
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "deadreckoning", "--out", tmp_path / "d", "--no-progress")
    assert rc == 0 and "duplicate event" in err
    rc, _, _ = run(capsys, "run", f"log:{sim_log}", "-e", "deadreckoning", "--out", tmp_path / "c", "--no-progress")
    dup, clean = metrics(tmp_path / "d"), metrics(tmp_path / "c")
    n = clean["events"]
    assert dup["input_problems"] == {"duplicate event": n} and dup["events"] == n
    assert dup["estimators"]["deadreckoning"]["ate_final_m"] == clean["estimators"]["deadreckoning"]["ate_final_m"]


def test_log_header_without_events(capsys, sim_log, tmp_path):
    log = tmp_path / "empty.jsonl"
    log.write_text(sim_log.read_text().splitlines()[0] + "\n")
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "rosam,ekf", "--out", tmp_path / "o", "--no-progress")
    one_line_error(rc, err, f"log:{log}", "no usable events")
    assert not (tmp_path / "o").exists()


def test_non_finite_values_never_reach_metrics_json(capsys, sim_log, tmp_path):
    """With the range limit lifted, 1e300 reaches the smoother and overflows its joint cost
    (graph.error) to inf in stats.startup_offset_starts and stats.refine_cost: the writer
    nulls them and says where, instead of losing the file."""
    def edit(i, r):
        if r["type"] == "range" and 500 <= i < 502:
            r["range"] = 1e300
        return r

    log = edited_log(sim_log, tmp_path / "big.jsonl", edit)
    cfg = tmp_path / "c.toml"
    cfg.write_text("[input]\nmax_range_m = 1e301\nmax_range_step_m = 1e301\n")  # both limits lifted
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "rosam", "--config", cfg, "--out", tmp_path / "o",
                     "--no-progress")
    assert rc == 0, err
    m = metrics(tmp_path / "o")
    assert any("non-finite value(s) written as null" in w for w in m["warnings"])
    assert "written as null" in err


# ---------------------------------------------------------------- configs


@pytest.mark.parametrize("text, key", [
    ("[ekf.noise]\nq_xy = nan\n", "ekf.noise.q_xy"),
    ("[run]\nstall_s = 0\n", "run.stall_s"),
    ("[input]\nmax_range_m = -1\n", "input.max_range_m"),
    ("[live]\nbaud = 0\n", "live.baud"),
    ("[live]\nread_timeout_s = 30.0\n", "live.read_timeout_s"),
    ("[sim]\nlayout = \"banana\"\n", "sim.layout"),
    ("[sim]\nrange_sigma = -0.1\n", "sim.range_sigma"),
    ("[sim]\nscenario = \"nosuch\"\n", "sim.scenario"),
])
def test_nonsense_setting_is_refused_naming_the_key(capsys, tmp_path, text, key):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--config", cfg, "--out", tmp_path / "o")
    one_line_error(rc, err, key)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text, key", [
    ("[rosam.range]\nsigma = inf\n", "rosam.range.sigma"),
    ("[rosam.range]\nrobust_kernel = \"banana\"\n", "rosam.range.robust_kernel"),
    ("[rosam.range]\nsigma = -0.1\n", "rosam.range.sigma"),
    ("[rosam.range]\nsigma = 0\n", "rosam.range.sigma"),
    ("[rosam.range]\nsigma = nan\n", "rosam.range.sigma"),
    ("[rosam.window]\nlag_s = 0\n", "rosam.window.lag_s"),
    ("[ekf.gate]\nnis_max = -1\n", "ekf.gate.nis_max"),
    ("[ekf.noise]\npredict_rate_hz = 0\n", "ekf.noise.predict_rate_hz"),
    ("[ekf.noise]\nrange_sigma = 0\n", "ekf.noise.range_sigma"),
    ("[ekf.noise]\nrange_sigma = -0.1\n", "ekf.noise.range_sigma"),
    ("[ekf.noise]\nq_xy = nan\n", "ekf.noise.q_xy"),
    ("[ekf.anchors]\ninit = \"banana\"\n", "ekf.anchors.init"),
    ("[rosam]\nrange_sigma = 0.5\n", "rosam.range_sigma"),  # an old flat key: unknown, named
])
def test_estimator_settings_out_of_range_exit_2(capsys, tmp_path, text, key):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc = cli_main(["run", SIM, "-e", "deadreckoning", "--config", str(cfg), "--out", str(tmp_path / "o"),
                   "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and key in err and len(err.strip().splitlines()) == 1, err


def test_config_that_is_not_utf8(capsys, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(b"[ekf.noise]\nq_xy = 0.02 # \xff\xfe\n")
    rc, _, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--config", cfg)
    one_line_error(rc, err, "not UTF-8", str(cfg))


def test_sim_option_out_of_range_is_refused(capsys, tmp_path):
    rc, _, err = run(capsys, "run", "sim?field_size=-5", "-e", "deadreckoning", "--out", tmp_path / "o")
    one_line_error(rc, err, "field_size")


def test_config_json_records_options_given_in_the_source_name(capsys, tmp_path):
    rc, _, err = run(capsys, "run", "sim:loop?field_size=30&duration_s=20", "-e", "deadreckoning",
                     "--out", tmp_path / "o", "--no-progress")
    assert rc == 0, err
    sim = json.loads((tmp_path / "o" / "config.json").read_text())["sim"]
    assert sim["scenario"] == "loop" and sim["field_size"] == 30.0 and sim["duration_s"] == 20.0
    assert sim["trajectory"] == "loop"  # from the scenario, not the [sim] default


# ---------------------------------------------------------------- sources


def test_bag_on_an_empty_folder_or_a_file_that_is_not_a_bag(capsys, tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "x.bag").write_text("not a bag\n")
    for spec, words in ((f"bag:{tmp_path / 'empty'}", "not a ROS 2 bag folder"),
                        (f"bag:{tmp_path / 'x.bag'}", "not a readable bag")):
        rc, _, err = run(capsys, "run", spec, "-e", "deadreckoning", "--out", tmp_path / "o")
        one_line_error(rc, err, "cannot read bag", words)


def test_non_finite_start_pose_or_anchor_in_a_log_header(capsys, sim_log, tmp_path):
    lines = sim_log.read_text().splitlines()
    head = json.loads(lines[0])
    head["meta"]["known_anchors"] = [{"id": "0", "x": "nan", "y": 0.0, "sigma": 0.1}]
    log = tmp_path / "h.jsonl"
    log.write_text("\n".join([json.dumps(head)] + lines[1:]) + "\n")
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "deadreckoning", "--out", tmp_path / "o")
    one_line_error(rc, err, "known anchor 0 has a non-finite position")


# ---------------------------------------------------------------- results folders


def test_unwritable_out_fails_before_the_computation(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, out, err = run(capsys, "run", SIM, "-e", "rosam", "--out", blocker / "sub")
    one_line_error(rc, err, "cannot write results to")
    assert out == ""  # no table: it failed before running anything
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            rc, out, err = run(capsys, "run", SIM, "-e", "rosam", "--out", ro / "o")
            one_line_error(rc, err, "cannot write results to")
        finally:
            ro.chmod(0o700)


def test_reused_results_folder_keeps_no_stale_file(capsys, tmp_path):
    out = tmp_path / "o"
    assert run(capsys, "run", SIM, "-e", "deadreckoning,ekf", "--out", out, "--no-progress")[0] == 0
    assert (out / "trajectory_ekf.tum").exists()
    assert run(capsys, "run", SIM, "-e", "deadreckoning", "--out", out, "--no-progress")[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json", "metrics.json", "trajectory_deadreckoning.tum", "trajectory_deadreckoning_online.tum"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_a_folder_with_other_files_is_never_replaced(capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    rc, out, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--out", tmp_path)
    one_line_error(rc, err, "not rosam results", "notes.txt")
    assert (tmp_path / "notes.txt").read_text() == "mine" and out == ""


def test_run_without_out_writes_results_and_latest(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(capsys, "run", SIM, "-e", "deadreckoning", "--no-progress")
    assert rc == 0, err
    latest = tmp_path / "results" / "latest"
    assert latest.is_symlink() and (latest / "metrics.json").is_file()
    assert f"results in results/{latest.resolve().name}/" in out


def test_export_refuses_to_overwrite_without_force(capsys, tmp_path):
    f = tmp_path / "x.jsonl"
    f.write_text("precious\n")
    rc, _, err = run(capsys, "export", SIM, "--out", f)
    one_line_error(rc, err, "exists", "--force")
    assert f.read_text() == "precious\n"
    rc, _, err = run(capsys, "export", SIM, "--out", f, "--force")
    assert rc == 0 and f.read_text().startswith('{"format":"rosam-log"')
    assert [p.name for p in tmp_path.iterdir()] == ["x.jsonl"]


# ---------------------------------------------------------------- what a run reports


def test_no_odometry_is_not_scored_as_perfect(capsys, tmp_path):
    rc, _, err = run(capsys, "run", "sim:noodom?duration_s=30", "-e", "deadreckoning,ekf", "--out",
                     tmp_path / "o", "--no-progress")
    assert rc == 0, err
    m = metrics(tmp_path / "o")["estimators"]
    assert m["deadreckoning"]["ate_final_m"] is None  # one pose: a rigid fit of it is exact (was 0.000)
    assert "deadreckoning:" in err and "no odometry in the stream" in err
    assert m["ekf"]["ate_online_m"] is not None
    assert (tmp_path / "o" / "trajectory_ekf_online.tum").stat().st_size > 0


def test_calibrate_odometry_plaza2_uses_the_valid_truth(capsys):
    rc, out, err = run(capsys, "calibrate", "odometry", "plaza2")
    assert rc == 0, err
    q_xy = float(next(line for line in out.splitlines() if line.startswith("q_xy")).split("=")[1])
    assert q_xy < 0.1  # was 1.07 (50x the default) from dead reckoning started at a heading off by pi
    # the source now turns Plaza2's backwards truth heading itself: nothing left to correct here,
    # while calibrate's own correction still finds a truth whose heading points backwards
    assert "heading" not in err
    import numpy as np

    from rosam.commands.calibrate import heading_offset
    from rosam.config import load_config
    from rosam.core.trajectory import Trajectory
    from rosam.sources import open_source
    g = open_source("plaza2", load_config()).meta.ground_truth.trajectory
    assert abs(heading_offset(g)) < 0.1
    flipped = Trajectory(g.t, np.column_stack([g.xy, g.poses[:, 2] + np.pi]))
    assert abs(abs(heading_offset(flipped)) - np.pi) < 0.1


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_or_sigterm_in_run_keeps_what_was_read(tmp_path, sig):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    # A shell that runs the suite as a background job hands its children SIGINT ignored, and
    # Python then keeps it ignored: the child gets the default back, as a terminal's would have.
    p = subprocess.Popen([sys.executable, "-m", "rosam", "run", "sim:long", "-e", "ekf", "--out", str(out),
                          "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 300
        while not any(x.name.startswith(".o.") for x in tmp_path.iterdir()):  # the run has started
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.05)
        time.sleep(1.5)
        p.send_signal(getattr(signal, sig))
        stdout, stderr = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130 and "Traceback" not in stderr
    assert "interrupted after" in stderr and str(out) in stderr
    m = metrics(out)
    assert m["interrupted"] is True and 0 < m["events"] < 200_000
    assert (out / "trajectory_ekf.tum").stat().st_size > 0 and "interrupted" in stdout


def test_far_anchor_claiming_a_tiny_sigma_is_warned(capsys, tmp_path):
    """field_size=1000: anchors that join the EKF at once (anchors.init = unknown, sigma 10 m)
    at a guess hundreds of metres off, which 120 s at 0.4 m/s cannot correct. (The smoother
    used to put one 1342 m off with a sigma of 20 m there; it now waits for the geometry.)"""
    cfg = tmp_path / "unknown.toml"
    cfg.write_text('[ekf.anchors]\ninit = "unknown"\n')
    rc, _, err = run(capsys, "run", "sim:default?field_size=1000", "-e", "ekf", "--config", cfg, "--out",
                     tmp_path / "o", "--no-progress")
    assert rc == 0, err
    assert "ekf: " in err and "anchor(s) further from the truth than 10 of their own sigmas" in err
    m = metrics(tmp_path / "o")["estimators"]["ekf"]
    assert m["anchors_overconfident"] and m["anchor_rmse_m"] > 100
