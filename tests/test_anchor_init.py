"""Anchor initialisation from data alone: the multi-hypothesis fit (rosam.core.hypotheses) on
crafted geometries, and the accumulating initialiser (rosam.smoother.anchor_init) on them and on
the real Plaza logs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rosam.core.hypotheses import assess, find_hypotheses
from rosam.core.multilateration import linear_solution, mirror, straightness
from rosam.smoother.anchor_init import AnchorInitializer
from rosam.smoother.config import AnchorInitConfig

ANCHOR = np.array([12.0, 7.0])


def _ranges(rng, path, anchor=ANCHOR, noise=0.1, outlier_rate=0.0):
    r = np.linalg.norm(path - anchor, axis=1) + rng.normal(0.0, noise, len(path))
    bad = rng.random(len(path)) < outlier_rate
    r[bad] += rng.uniform(1.0, 5.0, bad.sum())  # NLOS: always long
    return r


def _line(n=40):
    return np.stack([np.linspace(0.0, 20.0, n), np.zeros(n)], axis=1)


def _l_shape(n=30):
    a = np.stack([np.linspace(0.0, 15.0, n), np.zeros(n)], axis=1)
    b = np.stack([np.full(n, 15.0), np.linspace(0.0, 15.0, n)], axis=1)
    return np.concatenate([a, b])


def _circle(n=60, centre=(5.0, 0.0), radius=8.0):
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.stack([centre[0] + radius * np.cos(th), centre[1] + radius * np.sin(th)], axis=1)


def _feed(init, name, path, ranges, t0=0.0):
    out = None
    for k, (p, r) in enumerate(zip(path, ranges)):
        init.add(name, p, r, t0 + k)
        out = init.try_initialize(name) or out
    return out


# ---------------------------------------------------------------------------- pure function

def test_straight_line_keeps_both_mirror_hypotheses():
    rng = np.random.default_rng(0)
    path = _line()
    hyps = find_hypotheses(path, _ranges(rng, path), 0.5)
    plausible, ambiguous = assess(hyps)
    assert ambiguous and len(plausible) == 2
    a, b = plausible[0].xy, plausible[1].xy
    assert straightness(path) < 1e-6
    assert np.allclose(mirror(a, path), b, atol=1e-3)  # symmetric about the line
    assert {round(a[1]), round(b[1])} == {7, -7}
    assert min(np.linalg.norm(a - ANCHOR), np.linalg.norm(b - ANCHOR)) < 0.3
    assert abs(plausible[0].cost - plausible[1].cost) < 1e-6


@pytest.mark.parametrize("shape", [_l_shape, _circle])
def test_bent_path_resolves(shape):
    rng = np.random.default_rng(1)
    path = shape()
    plausible, ambiguous = assess(find_hypotheses(path, _ranges(rng, path), 0.5))
    assert not ambiguous and len(plausible) == 1
    assert np.linalg.norm(plausible[0].xy - ANCHOR) < 0.3
    assert plausible[0].inlier_fraction > 0.95
    assert plausible[0].sigma_max_m < 0.2


@pytest.mark.parametrize("shape", [_l_shape, _circle])
@pytest.mark.parametrize("seed", range(5))
def test_nlos_outliers_still_resolved(shape, seed):
    rng = np.random.default_rng(100 + seed)
    path = shape()
    r = _ranges(rng, path, noise=0.1, outlier_rate=0.05)
    r[rng.integers(0, len(r), 2)] += 3.0  # at least some outliers in every draw
    plausible, ambiguous = assess(find_hypotheses(path, r, 0.5))
    assert not ambiguous
    assert np.linalg.norm(plausible[0].xy - ANCHOR) < 0.5


def test_linear_solution_matches_on_clean_data():
    path = _circle()
    r = np.linalg.norm(path - ANCHOR, axis=1)
    assert np.allclose(linear_solution(path, r), ANCHOR, atol=1e-6)
    assert linear_solution(_line(), np.linalg.norm(_line() - ANCHOR, axis=1)) is None


def test_covariance_is_finite_and_matches_scatter():
    """The reported covariance should be about the true scatter of the estimate (within 2x)."""
    rng = np.random.default_rng(2)
    path = _l_shape()
    est, covs = [], []
    for _ in range(60):
        h = find_hypotheses(path, _ranges(rng, path, noise=0.3), 0.5)[0]
        est.append(h.xy)
        covs.append(h.cov)
    scatter = np.cov(np.array(est).T)
    mean_cov = np.mean(covs, axis=0)
    ratio = np.trace(scatter) / np.trace(mean_cov)
    assert 0.5 < ratio < 2.0


def test_degenerate_inputs_give_nothing_not_nan():
    still = np.zeros((30, 2))
    assert find_hypotheses(still, np.full(30, 10.0), 0.5) == []
    assert find_hypotheses(np.zeros((2, 2)), np.ones(2), 0.5) == []
    assert find_hypotheses(np.zeros((0, 2)), np.zeros(0), 0.5) == []
    path = _l_shape()
    r = np.linalg.norm(path - ANCHOR, axis=1)
    r[::7] = np.nan
    r[3] = -1.0
    hyps = find_hypotheses(path, r, 0.5)
    assert hyps and all(np.all(np.isfinite(h.xy)) and np.all(np.isfinite(h.cov)) for h in hyps)
    # mismatched lengths: nothing, no exception
    assert find_hypotheses(path, r[:-1], 0.5) == []


def test_anchor_on_the_path_line_is_finite():
    """Anchor on the line: the mirror pair collapses into one, covariance stays finite."""
    rng = np.random.default_rng(3)
    path = _line()
    anchor = np.array([30.0, 0.0])
    hyps = find_hypotheses(path, _ranges(rng, path, anchor=anchor), 0.5)
    assert hyps and np.linalg.norm(hyps[0].xy - anchor) < 2.0
    assert np.all(np.isfinite(hyps[0].cov))


# ---------------------------------------------------------------------------- accumulator

def test_initializer_line_then_turn():
    rng = np.random.default_rng(5)
    init = AnchorInitializer(AnchorInitConfig(min_ranges=10))
    line = _line()
    assert _feed(init, "a", line, _ranges(rng, line)) is None  # ambiguous -> None
    amb = init._tracks["a"].latest
    assert amb is not None and amb.ambiguous and len(amb.hypotheses) == 2
    turn = np.stack([np.full(20, 20.0), np.linspace(0.5, 10.0, 20)], axis=1)
    res = _feed(init, "a", turn, _ranges(rng, turn), t0=100.0)
    assert res is not None and not res.ambiguous
    assert np.linalg.norm(res.xy - ANCHOR) < 0.3
    assert res.n_used <= init.max_window
    assert np.all(np.isfinite(res.cov)) and res.cov.shape == (2, 2)
    assert init.try_initialize("a") is res  # sticky once resolved


def test_initializer_circle_resolves_with_outliers():
    rng = np.random.default_rng(6)
    init = AnchorInitializer(AnchorInitConfig(min_ranges=10))
    path = _circle(n=80)
    res = _feed(init, "b", path, _ranges(rng, path, outlier_rate=0.05))
    assert res is not None and np.linalg.norm(res.xy - ANCHOR) < 0.5
    assert res.inlier_fraction > 0.85 and res.rms_residual_m < 0.3


def test_initializer_stationary_robot_gives_none():
    rng = np.random.default_rng(7)
    init = AnchorInitializer(AnchorInitConfig(min_ranges=10))
    still = np.tile([[3.0, 4.0]], (100, 1)) + rng.normal(0.0, 0.01, (100, 2))
    assert _feed(init, "c", still, _ranges(rng, still)) is None
    assert init._tracks["c"].latest is None
    assert init.try_initialize("never-seen") is None


def test_initializer_ignores_bad_values_and_bounds_window():
    rng = np.random.default_rng(8)
    init = AnchorInitializer(AnchorInitConfig(max_window=50))
    init.add("d", np.array([np.nan, 0.0]), 5.0, 0.0)
    init.add("d", np.zeros(2), float("nan"), 0.0)
    init.add("d", np.zeros(2), -2.0, 0.0)
    init.add("d", "junk", 1.0, 0.0)
    assert init.rejected == 4
    path = _circle(n=400)
    res = _feed(init, "d", path, _ranges(rng, path))
    assert len(init.batch("d")[2]) <= 50 + 1
    assert res is not None and np.linalg.norm(res.xy - ANCHOR) < 0.3


def test_initializer_recomputes_only_every_k():
    rng = np.random.default_rng(9)
    init = AnchorInitializer(AnchorInitConfig(recompute_every=5))
    line = _line(60)
    _feed(init, "e", line, _ranges(rng, line))
    # 60 ranges, the first solve at min_ranges, then one per 5 new ranges
    assert init.solves <= 1 + (60 - init.min_ranges) // 5 + 1
    # a path that never turns: the backoff caps solves at about one per 20 ranges
    init = AnchorInitializer(AnchorInitConfig(recompute_every=5, max_backoff=4))
    line = _line(400)
    assert _feed(init, "e", line, _ranges(rng, line)) is None
    assert init.solves <= 400 // 20 + 5
    # a forced re-solve after a calibration change
    before = init.solves
    init.set_calibration(1.0, 0.0)
    init.try_initialize("e")
    assert init.solves == before + 1


def _long_ranger(rng, path, scale, offset=0.0, noise=0.1):
    return scale * np.linalg.norm(path - ANCHOR, axis=1) + offset + rng.normal(0.0, noise, len(path))


def test_set_calibration_corrects_ranges_before_solving():
    rng = np.random.default_rng(10)
    path = _l_shape()
    r = _long_ranger(rng, path, 1.07, 0.3)
    raw = _feed(AnchorInitializer(AnchorInitConfig(min_ranges=10)), "f", path, r)
    init = AnchorInitializer(AnchorInitConfig(min_ranges=10))
    init.set_calibration(1.07, 0.3)
    init.set_calibration(float("nan"), 0.0)  # ignored
    init.set_calibration(-1.0, 0.0)          # ignored
    cal = _feed(init, "f", path, r)
    assert raw is not None and cal is not None
    assert np.linalg.norm(cal.xy - ANCHOR) < 0.3 < np.linalg.norm(raw.xy - ANCHOR)


def test_consider_covariance_covers_an_uncalibrated_scale():
    """A 5 % long ranger moves the fit by more than the noise-only sigma; the reported
    covariance (with the scale term) must still cover the error, the fit sigma not."""
    rng = np.random.default_rng(11)
    path = _l_shape()
    res = _feed(AnchorInitializer(AnchorInitConfig(scale_sigma=0.05)), "g", path, _long_ranger(rng, path, 1.05))
    e = res.xy - ANCHOR
    assert e @ np.linalg.solve(res.cov, e) < 9.0
    assert np.linalg.norm(e) > 3.0 * res.fit_sigma_m
    assert math.sqrt(np.linalg.eigvalsh(res.cov)[-1]) > res.fit_sigma_m


# ---------------------------------------------------------------------------- real data

def _plaza_window(name, seconds):
    pytest.importorskip("gtsam")  # the logs ship inside the gtsam wheel
    from rosam.deadreckoning import dead_reckoned_ranges
    from rosam.sources import open_source

    src = open_source(name, None)
    rows = [(ev.t, ev.anchor, ev.range, xy) for ev, xy in dead_reckoned_ranges(src, src.meta.start_pose, seconds)]
    return src.meta.ground_truth, rows


@pytest.mark.parametrize("name,seconds", [("plaza1", 120.0), ("plaza2", 60.0)])
def test_plaza_every_beacon_initialised_on_the_right_side(name, seconds):
    """Initialise every beacon online from dead reckoning and raw (uncalibrated, ~7 % long)
    ranges; compare with the truth after aligning the DR window to GT (test only)."""
    from rosam.metrics import align_rigid_2d

    gt, rows = _plaza_window(name, seconds)
    init = AnchorInitializer(AnchorInitConfig(min_ranges=10))
    found = {}
    for t, a, r, xy in rows:
        init.add(a, xy, r, t)
        if a not in found:
            res = init.try_initialize(a)
            if res is not None:
                found[a] = res
    t = np.array([r[0] for r in rows])
    dr = np.array([r[3] for r in rows])
    T = align_rigid_2d(dr, gt.trajectory.positions_at(t))
    errs = {a: float(np.linalg.norm(T.apply(found[a].xy[None])[0] - np.asarray(gt.anchors[a])))
            for a in found}
    print(name, {a: round(e, 2) for a, e in sorted(errs.items())})
    assert set(found) == set(gt.anchors)
    # Uncalibrated ranges bias the fit outward by up to ~7 % of 20-70 m: several metres is
    # expected here (the smoother's calibrated batch solve removes it); a mirror or wrong
    # minimum would be tens of metres off.
    assert max(errs.values()) < 8.0
    assert all(np.all(np.isfinite(f.cov)) for f in found.values())


def test_module_does_not_import_gtsam():
    import subprocess
    import sys

    code = ("import sys, rosam.smoother.anchor_init, rosam.core.hypotheses, rosam.smoother.config; "
            "print('gtsam' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_stated_sigma_is_a_prior_the_fit_weighs_by_the_data():
    """A stated sigma is not taken at its word: the fit finds the ranges' own spread, reports a
    statement far from it (optimistic or pessimistic) and makes every decision in that spread's
    units. Ranges 20x noisier than they state over a 12 m path wait for more geometry (and say
    so), instead of entering at the statement or being refused for it; honest ones enter."""
    from rosam.smoother.anchor_init import AnchorInitializer

    rng = np.random.default_rng(5)
    anchor = np.array([4.0, 9.0])
    s = np.linspace(0, 2 * np.pi, 120)
    path = np.column_stack([5 + 6 * np.cos(s), 5 + 4 * np.sin(s)])
    true = np.linalg.norm(path - anchor, axis=1)
    for noise, stated, fixed, note in [(0.1, 0.1, True, None), (2.0, 0.1, False, "optimistic"),
                                       (0.05, 0.5, True, "pessimistic")]:
        init = AnchorInitializer(robust_scale_m=0.5)
        r = true + rng.normal(0, noise, len(true))
        for k in range(len(true)):
            init.add("A", path[k], r[k], float(k), stated)
            res = init.try_initialize("A")
        assert (res is not None) == fixed
        pending = init.pending(set())
        if fixed:
            assert np.linalg.norm(res.xy - anchor) < 3 * noise and "A" not in pending
            assert res.found_sigma_m == pytest.approx(noise, rel=0.3) and res.stated_sigma_m == stated
        else:
            assert f"stated sigma {stated:.2f} m is {note}" in pending["A"], pending
            assert "min_baseline_sigmas" in pending["A"]


def test_a_fit_that_is_not_accepted_says_why_it_waits():
    """The estimate's `pending` names what holds an anchor back, not "collecting ranges" once
    there are enough: a valley too long for the entry, a fit too uncertain, too few inliers."""
    from rosam.smoother.anchor_init import AnchorInitializer
    from rosam.smoother.config import AnchorInitConfig

    rng = np.random.default_rng(7)
    anchor = np.array([4.0, 9.0])
    s = np.linspace(0, 2 * np.pi, 120)
    path = np.column_stack([5 + 6 * np.cos(s), 5 + 4 * np.sin(s)])
    r = np.linalg.norm(path - anchor, axis=1) + rng.normal(0, 0.1, len(s))
    r[::3] += 4.0  # a third of them NLOS
    for cfg, why in [(AnchorInitConfig(), None),
                     (AnchorInitConfig(max_extent_sigmas=1e-3), "cost valley"),
                     (AnchorInitConfig(max_sigma_sigmas=1e-4), "fit too uncertain"),
                     (AnchorInitConfig(min_inlier_fraction=0.9), "too few ranges fit")]:
        init = AnchorInitializer(cfg, robust_scale_m=0.5)
        for k in range(len(s)):
            init.add("A", path[k], r[k], float(k))
            res = init.try_initialize("A")
        pending = init.pending(set())
        if why is None:
            assert res is not None and np.linalg.norm(res.xy - anchor) < 1.0 and not pending
        else:
            assert res is None and why in pending["A"], pending


@pytest.mark.parametrize("seed", [0, 1])
def test_the_initialiser_decides_alike_at_every_scale(seed):
    """Every decision is in the ranges' own noise units: the same geometry at 1/5, 1 and 40 times
    the size, with noise in proportion (a 2 m room, a plaza, an acoustic field) and ranges
    stating a sigma twice too large, fixes the anchor after about the same number of ranges and
    within its claimed sigma, though the initialiser's configured scale (0.5 m) is the same for
    all. (Ranges that state nothing start from that configured 0.5 m until the smoother has
    measured their noise: in a 2 m room their first anchor waits, see README.)"""
    rng = np.random.default_rng(seed)
    base_anchor = np.array([4.0, 9.0])
    s = np.linspace(0, 1.5 * np.pi, 150)
    path = np.column_stack([5 + 6 * np.cos(s), 5 + 4 * np.sin(s)])
    unit_noise = rng.standard_normal(len(s))
    found = []
    for size in (0.2, 1.0, 40.0):
        init = AnchorInitializer(robust_scale_m=0.5)
        p, a = path * size, base_anchor * size
        r = np.linalg.norm(p - a, axis=1) + 0.2 * size * unit_noise
        at = None
        for k in range(len(s)):
            init.add("A", p[k], r[k], float(k), 0.4 * size)
            res = init.try_initialize("A")
            if res is not None and at is None:
                at = (k, res.xy / size, res.fit_sigma_m / size)
        assert at is not None, (size, init.pending(set()))
        found.append(at)
    ks = [k for k, _, _ in found]
    cfg = AnchorInitConfig()
    # within one re-solve interval at its longest backoff: the same moment
    assert max(ks) - min(ks) <= cfg.max_backoff * cfg.recompute_every, ks
    for _, xy, sd in found:  # right, in proportion, within what the fit claims
        assert np.linalg.norm(xy - base_anchor) < 4.0 * sd
