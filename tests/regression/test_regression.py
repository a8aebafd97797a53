"""Regression: every ATE (online, final, refined) and anchor error of every estimator on the
real logs and seeded sim scenarios stays at or under its threshold in thresholds.toml.

Each (source, estimator) runs once per session as a task of rosam.bench, every selected case
at once on a process pool before the first test reads them. An estimator that cannot be
imported fails its cases (a broken gtsam install must not pass as green), and every
estimator must have thresholds."""
from __future__ import annotations

import pytest

import regression
from rosam.pipeline import available_estimators

AVAILABLE, MISSING = available_estimators(regression.ESTIMATORS)
THRESHOLDS = regression.load()


def _case_param(case: str, est: str):
    marks = [pytest.mark.slow] if case.startswith("plaza") else []
    return pytest.param(case, est, marks=marks, id=f"{case}-{est}")


@pytest.fixture(scope="module", autouse=True)
def _measure_selected_cases(request):
    """All the cases this run selected, measured in one batch (parallel across cases)."""
    cases = [item.callspec.params["case"] for item in request.session.items
             if item.module is request.module and hasattr(item, "callspec")
             and item.callspec.params.get("est") in AVAILABLE]
    if cases:
        regression.measure_many(cases, tuple(AVAILABLE), say=_terminal_line(request.config))


def _terminal_line(config):
    """A line on the terminal while the fixture measures, past pytest's output capture."""
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    capture = config.pluginmanager.get_plugin("capturemanager")
    if reporter is None:
        return None

    def say(line: str) -> None:
        if capture is not None:
            with capture.global_and_fixture_disabled():
                reporter.write_line(line)
        else:
            reporter.write_line(line)
    return say


@pytest.mark.parametrize("case,est", [_case_param(c, e) for c in regression.CASES for e in regression.ESTIMATORS])
def test_within_thresholds(case, est):
    if est in MISSING:
        pytest.fail(f"estimator {est} {MISSING[est]}: the regression suite needs every estimator")
    measured = regression.measure(case, tuple(AVAILABLE))[est]
    expected = THRESHOLDS.get(case, {}).get(est)
    assert expected, (f"no thresholds for {est} on {case} in {regression.THRESHOLDS.name}; measure them "
                      f"with scripts/update_thresholds.py --write (and review the diff)")
    failures = []
    for metric in regression.METRICS:
        entry, value = expected.get(metric), measured.get(metric)
        if entry is None and value is None:
            continue  # e.g. no refined trajectory for a filter, no anchors for dead reckoning
        if entry is None:
            failures.append(f"{metric} = {value:.4f} has no threshold")
        elif value is None:
            failures.append(f"{metric} not measured (was {entry['measured']:.4f})")
        elif value > regression.threshold(entry):
            failures.append(f"{metric} = {value:.4f} > threshold {regression.threshold(entry):.4f} "
                            f"(measured {entry['measured']:.4f}, {regression.margin_text(entry)})")
    assert not failures, f"{est} on {case}: " + "; ".join(failures)


def test_threshold_formula():
    assert regression.threshold({"measured": 2.0, "rel": 0.1, "abs_m": 0.05}) == pytest.approx(2.25)


def test_threshold_file_round_trips(tmp_path):
    cases = {"sim:nlos?seed=0": {"ekf": {"ate_final_m": {"measured": 0.1234, "rel": 0.1, "abs_m": 0.02},
                                         "ate_online_m": {"measured": 0.2, "rel": 0.05, "abs_m": 0.01,
                                                          "why": "a gate's decision flips"}}}}
    p = tmp_path / "t.toml"
    p.write_text(regression.dumps(cases))
    assert regression.load(p) == cases
    assert "# threshold 0.2200 (+5 % +10 mm)" in p.read_text()  # every line shows its margin


def test_every_margin_is_the_default_or_says_why():
    # the margins are what determinism allows (2 % + 5 mm); a wider one is a stated exception
    loose = [f"{case} {est} {metric}" for case, ests in THRESHOLDS.items() for est, metrics in ests.items()
             for metric, e in metrics.items()
             if (e["rel"], e["abs_m"]) != (regression.DEFAULT_MARGIN["rel"], regression.DEFAULT_MARGIN["abs_m"])
             and not e.get("why")]
    assert not loose, f"{len(loose)} entries with a margin other than 2 % + 5 mm and no why, e.g. {loose[:3]}"


def _update_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "update_thresholds.py"
    spec = importlib.util.spec_from_file_location("update_thresholds", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_update_script_flags_a_looser_threshold():
    diff = _update_script().diff
    e = lambda v: {"measured": v, "rel": 0.1, "abs_m": 0.02}  # noqa: E731
    old = {"plaza2": {"ekf": {"ate_final_m": e(0.5), "ate_online_m": e(0.5), "anchor_rmse_m": e(0.3)}}}
    new = {"plaza2": {"ekf": {"ate_final_m": e(0.6), "ate_online_m": e(0.4), "anchor_max_m": e(0.2)}}}
    lines, looser = diff(old, new)
    text = "\n".join(lines)
    assert looser == 1
    assert "LOOSER" in text and "tighter" in text and "new" in text and "removed" in text
    assert diff(old, old) == ([], 0)


def test_update_script_margin_resets_all_but_the_stated_exceptions():
    margin_of = _update_script().margin_of
    tight = {"rel": 0.02, "abs_m": 0.005}
    plain = {"measured": 0.5, "rel": 0.1, "abs_m": 0.02}
    wide = {"measured": 0.5, "rel": 0.3, "abs_m": 0.05, "why": "heavy tails"}
    assert margin_of(plain, tight) == tight
    assert margin_of(wide, tight) == {"rel": 0.3, "abs_m": 0.05, "why": "heavy tails"}
    assert margin_of(plain, None) == {"rel": 0.1, "abs_m": 0.02}  # without --margin, kept
    assert margin_of(None, None) == regression.DEFAULT_MARGIN
