"""`rosam compare` end to end: the results folder, metrics.json with the stream hash, the
report files, the default folder with its `latest` link, and runs without ground truth."""
from __future__ import annotations

import hashlib
import json
import struct
import subprocess
from pathlib import Path

import pytest

from rosam.cli import main as cli_main
from rosam.config import load_config
from rosam.core.events import event_key
from rosam.core.stream import checked_events
from rosam.core.errors import RosamError
from rosam.estimators import ESTIMATORS
from rosam.metrics import run_metrics
from rosam.commands.compare import folder_name
from rosam.report import DEFAULT_ESTIMATORS, available_estimators, compare
from rosam.sources import open_source

from test_report import rerun_binary

SHORT_SIM = "sim?duration_s=30"


def _compare(capsys, *args) -> tuple[int, str, str]:
    rc = cli_main(["compare", *map(str, args), "--no-progress"])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _check_folder(out: Path, names: list[str], has_truth: bool) -> dict:
    for f in ["metrics.json", "config.json", "report.md", "report.png", "compare.rrd"]:
        assert (out / f).is_file(), f
    for n in names:
        assert (out / f"trajectory_{n}.tum").is_file()
    m = json.loads((out / "metrics.json").read_text())
    assert list(m["estimators"]) == names
    assert {"source", "duration_s", "events", "input_problems", "stream_hash", "stream_identical"} <= set(m)
    assert m["stream_identical"] is True and len(m["stream_hash"]) == 64
    for e in m["estimators"].values():
        assert e["stream_hash"] == m["stream_hash"]
        assert (e["ate_final_m"] is not None) == has_truth
    png = (out / "report.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and 20_000 < len(png) < 3_000_000
    w, h = struct.unpack(">II", png[16:24])
    assert w >= 1200 and h >= 700
    md = (out / "report.md").read_text()
    assert all(f"| {n}" in md or f" {n} |" in md for n in names)
    exe = rerun_binary()
    if exe is not None:
        v = subprocess.run([exe, "rrd", "verify", str(out / "compare.rrd")], capture_output=True, text=True,
                           timeout=120)
        assert v.returncode == 0, v.stderr
    return m


@pytest.fixture(scope="module")
def plaza2_dr(tmp_path_factory):
    out = tmp_path_factory.mktemp("plaza2") / "cmp"
    rc = cli_main(["compare", "plaza2", "--estimators", "deadreckoning", "--out", str(out), "--no-progress"])
    return rc, out


def test_plaza2_deadreckoning_end_to_end(plaza2_dr):
    rc, out = plaza2_dr
    assert rc == 0
    m = _check_folder(out, ["deadreckoning"], has_truth=True)
    assert m["source"] == "plaza2" and m["events"] > 5000
    # same figures as `rosam run` would give: dead reckoning on Plaza2 is ~15.8 m
    assert 10.0 < m["estimators"]["deadreckoning"]["ate_final_m"] < 25.0


def test_metrics_have_the_shape_of_run(plaza2_dr, tmp_path):
    _, out = plaza2_dr
    cmp = json.loads((out / "metrics.json").read_text())
    rc = cli_main(["run", "plaza2", "-e", "deadreckoning", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    run = json.loads((tmp_path / "metrics.json").read_text())
    assert set(cmp) - set(run) == {"stream_hash", "stream_identical"}
    assert set(cmp["estimators"]["deadreckoning"]) - set(run["estimators"]["deadreckoning"]) == {"stream_hash"}
    assert cmp["estimators"]["deadreckoning"]["ate_final_m"] == run["estimators"]["deadreckoning"]["ate_final_m"]


def test_short_sim_with_every_available_estimator(tmp_path, capsys):
    names, _ = available_estimators(DEFAULT_ESTIMATORS)
    rc, stdout, err = _compare(capsys, SHORT_SIM, "--out", tmp_path)
    assert rc == 0, err
    _check_folder(tmp_path, names, has_truth=True)
    assert "rerun " in stdout and "compare.rrd" in stdout


def test_every_estimator_consumed_the_stream_a_fresh_reading_gives():
    """The proof that both read the same events: each estimator's hash equals a hash of the
    checked stream read independently."""
    names, _ = available_estimators(DEFAULT_ESTIMATORS)
    names = names + ["deadreckoning"] if names == ["deadreckoning"] else names
    config = load_config(None)
    res = compare(SHORT_SIM, list(dict.fromkeys(names)), config, out=None, progress=False, refine=False)
    src = open_source(SHORT_SIM, config)
    h = hashlib.sha256()
    for ev in checked_events(src, src.problems):
        h.update(event_key(ev).encode())
    assert res.metrics["stream_hash"] == h.hexdigest()
    assert {run.stream_hash for run in res.pipeline.result.runs.values()} == {h.hexdigest()}


def test_a_stream_that_differs_is_flagged():
    from rosam.report import add_stream_hash

    class R:
        def __init__(self, h):
            self.stream_hash = h

    class Result:
        runs = {"a": R("1"), "b": R("2")}

    m = add_stream_hash({"estimators": {"a": {}, "b": {}}}, Result())
    assert m["stream_identical"] is False and m["stream_hash"] is None


def test_without_ground_truth(tmp_path, capsys):
    log = tmp_path / "sim.jsonl"
    assert cli_main(["export", SHORT_SIM, "--out", str(log)]) == 0
    lines = log.read_text().splitlines()
    head = json.loads(lines[0])
    head["meta"]["ground_truth"] = None
    log.write_text("\n".join([json.dumps(head)] + lines[1:]) + "\n")
    out = tmp_path / "cmp"
    rc, _, err = _compare(capsys, f"log:{log}", "--out", out)
    assert rc == 0, err
    names, _ = available_estimators(DEFAULT_ESTIMATORS)
    m = _check_folder(out, names, has_truth=False)
    for e in m["estimators"].values():
        assert e["ate_online_m"] is None and e["anchor_rmse_m"] is None
    assert "no ground truth" in (out / "report.md").read_text()


def test_default_folder_and_latest_link(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    outs = []
    for _ in range(2):
        rc, stdout, err = _compare(capsys, SHORT_SIM, "-e", "deadreckoning", "--no-rrd")
        assert rc == 0, err
        outs.append(sorted(p for p in (tmp_path / "results").iterdir() if not p.is_symlink()))
    folders = outs[-1]
    assert len(folders) == 2 and all(p.name.startswith("sim_duration_s-30_") for p in folders)
    latest = tmp_path / "results" / "latest"
    assert latest.is_symlink() and latest.resolve() == folders[-1].resolve()
    assert (latest / "metrics.json").is_file() and not (latest / "compare.rrd").exists()


def test_folder_names_are_safe():
    assert folder_name("sim:nlos?seed=3") == "sim_nlos_seed-3"
    assert folder_name("log:/tmp/a b.jsonl") == "log_tmp_a_b.jsonl"
    assert "/" not in folder_name("log:../../x")


def test_missing_estimator_is_skipped_with_a_warning(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(ESTIMATORS, "ghost", ("rosam.no_such_module", "Ghost", "deadreckoning", "missing"))
    rc, _, err = _compare(capsys, SHORT_SIM, "-e", "ghost,deadreckoning", "--out", tmp_path, "--no-rrd")
    assert rc == 0
    assert "skipping estimator 'ghost'" in err
    assert "`ghost` (cannot be imported" in (tmp_path / "report.md").read_text()
    assert list(json.loads((tmp_path / "metrics.json").read_text())["estimators"]) == ["deadreckoning"]
    rc, _, err = _compare(capsys, SHORT_SIM, "-e", "ghost", "--out", tmp_path)
    assert rc == 2 and "none of the estimators" in err and "Traceback" not in err


def test_unknown_source_is_one_line(capsys):
    rc, _, err = _compare(capsys, "nosuch", "-e", "deadreckoning", "--out", "/tmp/never")
    assert rc == 2 and err.strip().count("\n") == 0 and "unknown source" in err
