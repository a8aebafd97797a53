"""Issue 25, values that crashed a run or degraded it silently: a NaN in the header's ground
truth, truth on another clock, range sigmas of 1e-6, a covariance that is not positive definite,
a 4 MB anchor id, a TOML of 5000 nested arrays, a sim too large for memory, a capture rate past
its limit, a 36-event DWM1001 capture. Each ends with exit 0 or 2, one line or a warning naming
the problem, and results for what was usable."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli_helpers import metrics, one_line_error
from cli_helpers import run_quiet as run
from rosam.cli import main as cli_main

SIM = "sim?duration_s=20"
FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("log") / "sim.jsonl"
    assert cli_main(["export", SIM, "--out", str(p)]) == 0
    return p


def edited(src: Path, dst: Path, edit=None, header=None) -> Path:
    lines = src.read_text().splitlines()
    head = json.loads(lines[0])
    if header is not None:
        header(head["meta"])
    out = [json.dumps(head)]
    for i, line in enumerate(lines[1:]):
        rec = json.loads(line)
        out.append(json.dumps(edit(i, rec) if edit else rec))
    dst.write_text("\n".join(out) + "\n")
    return dst


def test_a_nan_pose_in_the_header_truth_is_left_out_and_metrics_written(capsys, sim_log, tmp_path):
    def nan_pose(meta):
        meta["ground_truth"]["poses"][5][0] = float("nan")

    log = edited(sim_log, tmp_path / "nan.jsonl", header=nan_pose)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "ekf", "--out", tmp_path / "o")
    assert rc == 0, err
    assert "ground truth: 1 of 201 pose(s) left out" in err
    assert metrics(tmp_path / "o")["estimators"]["ekf"]["ate_final_m"] < 0.2


def test_truth_on_another_clock_is_warned(capsys, sim_log, tmp_path):
    def shift(meta):
        meta["ground_truth"]["t"] = [t + 1000.0 for t in meta["ground_truth"]["t"]]

    log = edited(sim_log, tmp_path / "clock.jsonl", header=shift)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "ekf", "--out", tmp_path / "o")
    assert rc == 0 and "another clock?" in err and "0 % overlap" in err, err
    assert any("another clock" in w for w in metrics(tmp_path / "o")["warnings"])


def test_range_sigmas_of_a_micrometre_are_ignored_and_counted(capsys, sim_log, tmp_path):
    def tiny(i, r):
        if r["type"] == "range":
            r["sigma"] = 1e-6
        return r

    log = edited(sim_log, tmp_path / "sigma.jsonl", tiny)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "rosam,ekf", "--out", tmp_path / "o")
    assert rc == 0 and "invalid range sigma" in err and "input.min_range_sigma_m" in err, err
    for name, e in metrics(tmp_path / "o")["estimators"].items():
        assert e["ranges_used"] > 500, name


def test_an_estimator_that_uses_no_range_is_warned(capsys, sim_log, tmp_path):
    cfg = tmp_path / "c.toml"
    # the 1e-6 sigmas through, as before; and a survey that never joins an anchor, so the EKF
    # uses none of them (it now weighs a statement by the data, which used to refuse these)
    cfg.write_text("[input]\nmin_range_sigma_m = 0.0\n[ekf.survey]\nmin_ranges = 100000\nmax_ranges = 100000\n")

    def tiny(i, r):
        if r["type"] == "range":
            r["sigma"] = 1e-6
        return r

    log = edited(sim_log, tmp_path / "sigma.jsonl", tiny)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "ekf,deadreckoning", "--config", cfg, "--out", tmp_path / "o")
    assert rc == 0
    assert "ekf: used none of the 1600 ranges" in err and "deadreckoning: used none" not in err, err


def test_an_odometry_covariance_that_is_not_positive_definite_is_refused(capsys, sim_log, tmp_path):
    n = []

    def singular(i, r):
        if r["type"] == "odom" and i > 100 and len(n) < 10:
            r["cov"] = [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            n.append(i)
        return r

    log = edited(sim_log, tmp_path / "cov.jsonl", singular)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "ekf", "--out", tmp_path / "o")
    assert rc == 0 and "positive definite" in err, err
    assert metrics(tmp_path / "o")["input_problems"] == {"invalid odometry covariance": 10}


def test_a_huge_anchor_id_is_dropped_and_metrics_stay_small(capsys, sim_log, tmp_path):
    def huge(i, r):
        if i == 300 and r["type"] == "range":
            r["anchor"] = "A" * (4 << 20)
        return r

    log = edited(sim_log, tmp_path / "id.jsonl", huge)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "rosam,ekf", "--out", tmp_path / "o")
    assert rc == 0, err[:500]
    assert "input.max_anchor_id_chars" in err and len(err) < 5000
    assert (tmp_path / "o" / "metrics.json").stat().st_size < 200_000
    assert metrics(tmp_path / "o")["input_problems"] == {"invalid anchor id": 1}


def test_a_toml_of_5000_nested_arrays_is_one_line(capsys, tmp_path):
    cfg = tmp_path / "deep.toml"
    cfg.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    rc, _, err = run(capsys, "run", "sim?duration_s=5", "-e", "deadreckoning", "--config", cfg)
    one_line_error(rc, err, "nests arrays or tables too deeply")


@pytest.mark.parametrize("how", ["config", "option"])
def test_a_sim_larger_than_memory_allows_is_refused_before_anything_is_allocated(capsys, tmp_path, how):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[sim]\nduration_s = 1e7\n")
    args = ["--config", cfg] if how == "config" else []
    spec = "sim" if how == "config" else "sim?duration_s=1e7"
    rc, _, err = run(capsys, "run", spec, "-e", "deadreckoning", *args, "--out", tmp_path / "o")
    one_line_error(rc, err, "max_events")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("rate, words", [("1e300", "<= 10000"), ("inf", "finite"), ("nan", "positive")])
def test_a_capture_rate_past_its_limit_is_refused(capsys, tmp_path, rate, words):
    rc, _, err = run(capsys, "run", f"capture:{FIXTURES / 'dwm1001_minicom_lec.log'}?rate={rate}", "-e", "ekf",
                     "--out", tmp_path / "o")
    one_line_error(rc, err, "rate", words)


def test_a_short_dwm1001_capture_refines_without_an_internal_error(capsys, tmp_path):
    rc, _, err = run(capsys, "run", f"capture:{FIXTURES / 'dwm1001_minicom_lec.log'}", "-e", "rosam",
                     "--out", tmp_path / "o")
    assert rc == 0 and "internal error" not in err, err
    m = metrics(tmp_path / "o")
    assert m["events"] == 36 and m["estimators"]["rosam"]["internal_errors"] == 0


def test_9999_m_ranges_among_3_m_ones_are_dropped_as_jumps(capsys, sim_log, tmp_path):
    n = []

    def far(i, r):
        if r["type"] == "range" and i % 20 == 0:
            r["range"] = 9999.0
            n.append(i)
        return r

    log = edited(sim_log, tmp_path / "far.jsonl", far)
    rc, _, err = run(capsys, "run", f"log:{log}", "-e", "rosam,ekf", "--out", tmp_path / "o")
    assert rc == 0 and "range jump" in err and "input.max_range_step_m" in err, err
    m = metrics(tmp_path / "o")
    assert m["input_problems"] == {"range jump": len(n)}
    for name, e in m["estimators"].items():
        assert e["ranges_used"] > 800 and e["ate_final_m"] < 0.1, name


def test_a_range_that_stays_at_its_new_distance_is_taken_after_three():
    from rosam.core.events import RangeEvent
    from rosam.core.source import Problems
    from rosam.core.stream import checked_events

    rs = [3.0, 3.0, 500.0, 500.0, 500.0, 500.0]
    p = Problems()
    kept = [e.range for e in checked_events([RangeEvent(0.01 * i, "a", r) for i, r in enumerate(rs)], p)]
    assert kept == [3.0, 3.0, 500.0, 500.0] and p.as_dict() == {"range jump": 2}


def test_a_pyfg_vertex_repeated_with_another_value_is_reported_and_the_first_kept(capsys, tmp_path):
    f = tmp_path / "g.pyfg"
    f.write_text("VERTEX_SE2 0 A0 0 0 0\nVERTEX_SE2 0 A1 1 0 0\nVERTEX_SE2 0 A1 7 7 0\nVERTEX_SE2 0 A2 2 0 0\n"
                 "VERTEX_XY L0 5 5\nVERTEX_XY L0 5 5\n"
                 "EDGE_SE2 0 A0 A1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 0 A1 A2 1 0 0 1 0 0 1 0 1\n"
                 "EDGE_RANGE 0 A1 L0 5.6 0.01\nEDGE_RANGE 0 A2 L0 5.8 0.01\n")
    from rosam.config import Config
    from rosam.sources import open_source

    src = open_source(f"pyfg:{f}", Config())
    list(src)
    assert src.problems.as_dict() == {"conflicting repeated vertex": 1}
    assert "A1 given again" in src.problems.messages[0]
    assert src.meta.ground_truth.trajectory.poses[1].tolist() == [1.0, 0.0, 0.0]
