"""A stated start pose that contradicts the known anchors is noticed (issue 22, item 6): both
estimators judge it in sigmas of the anchors' own start, take the anchors' start when it is
refuted, warn, and keep a pose that agrees exactly as stated."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rosam.config import load_config
from rosam.core.heading import start_misfit
from rosam.core.trajectory import TrajectoryRecorder
from rosam.pipeline import run_pipeline

CONFIG = load_config(None)
SHORT = "sim:known?duration_s=60"


def _run(spec: str):
    res = run_pipeline(spec, ["rosam", "ekf", "deadreckoning"], CONFIG, refine=False, progress=False)
    return res.metrics


def test_start_misfit_measures_turn_and_shift_in_sigmas():
    rng = np.random.default_rng(0)
    anchors = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    start = np.array([3.0, 4.0])
    path = start + np.column_stack([np.linspace(0, 3, 40), np.linspace(0, 1, 40)])  # true, heading 0
    turn, shift = 0.4, np.array([0.5, -0.3])
    c, s = math.cos(turn), math.sin(turn)
    # the stated start was off: its dead-reckoned path is the true one turned by -turn about it, moved by -shift
    stated = start - shift + (path - start) @ np.array([[c, s], [-s, c]]).T
    idx = rng.integers(0, 4, len(path))
    z = np.linalg.norm(path - anchors[idx], axis=1) + rng.normal(0, 0.05, len(path))
    fit = start_misfit(start - shift, stated, anchors[idx], z, 0.05)
    assert fit.turn == pytest.approx(turn, abs=0.05)
    assert fit.shift == pytest.approx(shift, abs=0.1)
    turn_s, shift_s = fit.sigmas()
    assert turn_s > 5 and shift_s > 5
    agree = start_misfit(start, path, anchors[idx], z, 0.05)
    assert max(agree.sigmas()) < 5


def test_recorder_pose_at():
    rec = TrajectoryRecorder()
    for t in range(5):
        rec.append(float(t), (t, 0.0, 0.0))
    assert rec.pose_at(2.5)[0] == 2.0 and rec.pose_at(4.0)[0] == 4.0 and rec.pose_at(-1) is None


@pytest.mark.parametrize("error", ["start_heading_error=3.14159", "start_shift_error=3"])
def test_a_contradicting_start_pose_is_refuted_and_warned(error):
    m = _run(f"{SHORT}&{error}")
    good = _run(f"{SHORT}&start_pose_known=false")  # refuted, a start pose is as good as none
    for name in ("rosam", "ekf"):
        e = m["estimators"][name]
        assert "start_pose_contradicted" in e["stats"], name
        assert any(w.startswith(f"{name}: the start pose contradicts the known anchors") for w in m["warnings"])
        # the anchors fix the frame: the track is as good as with no start pose given, in the
        # anchors' frame too (unaligned), not only after the alignment that hides a frame error
        for k in ("ate_final_m", "ate_unaligned_m"):
            assert e[k] <= good["estimators"][name][k] + 0.05, (name, k)


def test_a_start_pose_that_agrees_is_kept_without_warning():
    m = _run(SHORT)
    assert not any("start pose contradicts" in w for w in m["warnings"])
    for name in ("rosam", "ekf"):
        s = m["estimators"][name]["stats"]
        assert "start_pose_contradicted" not in s
        assert max(s["start_check"]["turn_sigmas"], s["start_check"]["shift_sigmas"]) < 5


def test_the_check_fits_at_most_ten_times_a_second_and_reaches_the_same_verdict(monkeypatch):
    """Issue 26: beside a running filter the check fixes the start at most once per 0.1 s of
    data (a fix per range cost 18 ms with 64 known anchors, 330 of them in the 4 s a check
    lasted); it comes to the verdict a hold fitting every range comes to."""
    import rosam.core.trilateration as tri
    from ekf_baseline.ekf import CHECK_FIT_EVERY_S, EKF
    from ekf_baseline.start import StartHold, start_sigmas
    from rosam.core.events import RangeEvent
    from rosam.core.source import EstimatorContext
    from rosam.sources import open_source

    src = open_source("sim?n_anchors=64&layout=random&field_size=20&duration_s=8&range_rate=1.25"
                      "&known_anchors=true", CONFIG)
    events = list(src)
    fits = {"n": 0}
    fix = tri.fix_position

    def counted(*a, **k):
        fits["n"] += 1
        return fix(*a, **k)

    monkeypatch.setattr(tri, "fix_position", counted)
    ekf = EKF(CONFIG.ekf, EstimatorContext.from_meta(src.meta))
    first = next(ev.t for ev in events if isinstance(ev, RangeEvent))
    for ev in events:
        ekf.process(ev)
        if ekf._check is None:
            break
    n, lasted = fits["n"], ev.t - first
    check = ekf.stats.extra["start_check"]
    assert n <= lasted / CHECK_FIT_EVERY_S + 2, (n, lasted)  # 330 when every range was fitted
    eager = StartHold({a.id: (a.x, a.y) for a in src.meta.known_anchors}, CONFIG.ekf.start, CONFIG.ekf.noise.range_sigma)
    found = None
    for ev in events:
        found = found or eager.add(ev)
    m = start_sigmas(found, ekf._track.pose_at(found.t), CONFIG.ekf.start)
    limit = CONFIG.ekf.start.check_sigmas
    assert max(m.turn_sigmas, m.shift_sigmas) < limit / 2 and max(check["turn_sigmas"], check["shift_sigmas"]) < limit / 2
    assert check["heading_found"] and "start_pose_contradicted" not in ekf.stats.extra


def test_a_first_fix_that_the_next_round_contradicts_does_not_refute_a_right_start():
    """A first fix from three anchors, one range an outlier, lands on the mirror image of the
    true start; the next rounds put the fixes 5 m away at once. Fitting every range, the hold
    ends there with no heading (the robot has not moved) and the stated start stands; the
    check must not wait for the filter's motion before it sees that jump (it then found a
    confident heading about the wrong fix, refuted the right start and tracked 5 m off)."""
    from ekf_baseline.ekf import EKF
    from rosam.core.events import OdometryEvent, RangeEvent
    from rosam.core.source import EstimatorContext, KnownAnchor

    anchors = {"A": (0.0, 0.0), "B": (0.0, 5.0), "C": (5.0, 0.0), "D": (5.0, 5.0)}
    ctx = EstimatorContext(start_pose=(2.5, 2.5, 0.0), known_anchors=tuple(KnownAnchor(a, *xy, 0.05) for a, xy in anchors.items()))
    ekf = EKF(CONFIG.ekf, ctx)
    rng = np.random.default_rng(0)
    x = 2.5
    for k in range(60):  # 6 s at 10 Hz, 0.5 m/s along x
        t = 10.0 + 0.1 * k
        if k:
            x += 0.05
            ekf.process(OdometryEvent.unicycle(t, 0.05, 0.0))
        for a, (ax, ay) in anchors.items():
            r = math.hypot(x - ax, 2.5 - ay) + rng.normal(0.0, 0.03)
            if k == 0 and a == "D":
                continue  # the first round misses D ...
            if k == 0 and a == "C":
                r = math.hypot(-2.5 - ax, 2.5 - ay)  # ... and C's range fits the mirror image
            ekf.process(RangeEvent(t + 0.01, a, r))
    assert "start_check" in ekf.stats.extra
    assert "start_pose_contradicted" not in ekf.stats.extra, ekf.stats.extra
    assert abs(ekf.x[0] - x) < 0.3 and abs(ekf.x[1] - 2.5) < 0.3
