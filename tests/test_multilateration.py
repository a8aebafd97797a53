"""The one robust multilateration (rosam.core.multilateration): crafted geometries, the
mirror case, outliers, and independence of the frame the points are given in."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rosam.core.multilateration import mirror, multilaterate


def _rot(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def test_straight_path_is_ambiguous_until_it_turns_and_outliers_do_not_drag_it():
    rng = np.random.default_rng(7)
    anchor = np.array([3.0, 4.0])
    line = np.column_stack([np.linspace(0, 10, 60), np.zeros(60)])
    r = np.linalg.norm(line - anchor, axis=1) + rng.normal(0, 0.05, 60)
    fit = multilaterate(line, r)
    assert fit is not None and fit.runner_up_gap < 1.0  # mirror image (3, -4) fits as well
    turn = np.column_stack([np.full(30, 10.0), np.linspace(0, 6, 30)])
    pts = np.vstack([line, turn])
    r = np.concatenate([r, np.linalg.norm(turn - anchor, axis=1) + rng.normal(0, 0.05, 30)])
    r[::15] += 4.0  # a few multipath outliers
    fit = multilaterate(pts, r)
    assert fit.runner_up_gap > 25.0
    assert np.linalg.norm(fit.xy - anchor) < 0.1
    assert np.sqrt(np.max(np.linalg.eigvalsh(fit.cov))) < 0.1


def test_heavy_one_sided_nlos_does_not_drag_the_fit():
    # 20 % of the ranges 1-10 m too long (NLOS only lengthens): a one-pass robust fit was
    # dragged metres off with a small sigma; the refit with a re-estimated scale is not.
    rng = np.random.default_rng(11)
    anchor = np.array([2.0, 7.0])
    s = np.linspace(0, 1.5 * np.pi, 300)
    pts = np.column_stack([5 + 4 * np.cos(s), 5 + 4 * np.sin(s)])
    r = np.linalg.norm(pts - anchor, axis=1) + rng.normal(0, 0.08, len(s))
    bad = rng.random(len(s)) < 0.2
    r[bad] += rng.uniform(1.0, 10.0, bad.sum())
    fit = multilaterate(pts, r)
    assert np.linalg.norm(fit.xy - anchor) < 0.1
    assert fit.sigma < 0.15  # the scale is the inliers', not the outliers'


@pytest.mark.parametrize("angle", [0.4, 1.3, 2.9, -2.2])
def test_the_fit_does_not_depend_on_the_frame(angle):
    # A bent path and one far anchor: rotating and translating everything moves the fit with
    # it and leaves its cost, gap and covariance's eigenvalues unchanged.
    rng = np.random.default_rng(5)
    s = np.linspace(0, 1.0, 120)
    pts = np.column_stack([20 * s, 3 * s ** 2])
    anchor = np.array([6.0, 11.0])
    r = np.linalg.norm(pts - anchor, axis=1) + rng.normal(0, 0.1, len(s))
    a = multilaterate(pts, r)
    R, t = _rot(angle), np.array([40.0, -17.0])
    b = multilaterate(pts @ R.T + t, r)
    assert np.allclose(b.xy, R @ a.xy + t, atol=1e-6)
    assert b.cost == pytest.approx(a.cost, rel=1e-6) and b.runner_up_gap == pytest.approx(a.runner_up_gap, rel=1e-6)
    assert np.allclose(np.linalg.eigvalsh(b.cov), np.linalg.eigvalsh(a.cov), rtol=1e-6)


def test_mirror_reflects_across_the_main_axis():
    pts = np.column_stack([np.linspace(0, 10, 11), np.full(11, 2.0)])
    assert mirror(np.array([3.0, 5.0]), pts) == pytest.approx([3.0, -1.0])


def test_too_few_or_bad_points_give_none():
    assert multilaterate(np.zeros((3, 2)), np.ones(3)) is None
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert multilaterate(pts, np.array([1.0, np.nan, 1.0, 1.0])) is None


# ---------------------------------------------------------------------------- primitives

@pytest.mark.parametrize("loss", ["soft_l1", "huber", "cauchy", "linear", "truncated"])
def test_each_loss_weight_is_the_derivative_of_its_rho(loss):
    from rosam.core.multilateration import rho, weight

    z = np.array([0.01, 0.5, 2.0, 7.0, 20.0])  # away from the kinks of huber (1) and truncated (9)
    h = 1e-6
    assert np.allclose(weight(z, loss), (rho(z + h, loss) - rho(z - h, loss)) / (2 * h), atol=1e-6)


def test_irls_refines_many_starts_as_it_refines_each():
    from rosam.core.multilateration import irls

    rng = np.random.default_rng(3)
    s = np.linspace(0, 2.0, 80)
    pts = np.column_stack([10 * np.cos(s), 10 * np.sin(s)])
    anchor = np.array([4.0, 12.0])
    r = np.linalg.norm(pts - anchor, axis=1) + rng.normal(0, 0.05, len(s))
    starts = np.array([[3.0, 10.0], [6.0, 14.0], [0.0, 11.0]])
    together = irls(starts, pts, r, 0.1, iterations=60, step_tol=1e-10)
    for k in range(3):
        assert np.allclose(together[k], irls(starts[k], pts, r, 0.1, iterations=60, step_tol=1e-10)[0], atol=1e-7)
    assert np.all(np.linalg.norm(together - anchor, axis=1) < 0.1)


@pytest.mark.parametrize("seed", range(4))
def test_the_hypotheses_are_polished_to_the_robust_minimum_on_a_nearly_straight_path(seed):
    # 15 m of a slightly bent path, the anchor 40-55 m away nearly on its axis (a smoother
    # start-up in an 80 m field): the cost valley is long and flat, where a Levenberg-damped
    # step crawls (it stopped 0.1-0.7 m short); the polish must end at a stationary point.
    from rosam.core.hypotheses import find_hypotheses
    from rosam.core.multilateration import residuals, weight

    rng = np.random.default_rng(seed)
    x = np.linspace(-11.5, 3.5, 120)
    pts = np.column_stack([x, 0.004 * x ** 2 + 0.017 * x])
    r = np.linalg.norm(pts - [-51.6, 1.7], axis=1) + rng.normal(0, 0.09, len(x))
    best = find_hypotheses(pts, r, 0.5)[0]
    f = residuals(best.xy, pts, r)
    J = (best.xy - pts) / np.linalg.norm(best.xy - pts, axis=1)[:, None]
    assert np.linalg.norm(J.T @ (weight((f / 0.5) ** 2, "soft_l1") * f)) < 1e-6


def test_straightness_and_baseline():
    from rosam.core.multilateration import baseline_m, straightness

    line = np.column_stack([np.linspace(0, 10, 20), np.zeros(20)])
    assert straightness(line) < 1e-9 and baseline_m(line) == pytest.approx(10.0)
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    assert straightness(np.column_stack([np.cos(th), np.sin(th)])) == pytest.approx(1.0)
    assert straightness(np.zeros((1, 2))) == 0.0 and baseline_m(np.zeros((1, 2))) == 0.0
