"""The smoother's own maths: the calibrated range factor's Jacobians against finite
differences (through gtsam's linearisation, so the tangent convention is checked too), and
the numpy Pose2 composition / covariance propagation against gtsam."""
import math

import gtsam
import numpy as np
import pytest

from rosam.smoother import factors as F
from rosam.core.events import OdometryEvent
from rosam.core.se2 import increment
from rosam.smoother.motion import Increment, adjoint, between, compose, interpolate_step, inverse

RNG = np.random.default_rng(7)


def _values(pose, anchor, calib):
    v = gtsam.Values()
    v.insert(1, gtsam.Pose2(*pose))
    v.insert(2, np.asarray(anchor, dtype=float))
    v.insert(3, np.asarray(calib, dtype=float))
    return v


def _numeric_jacobians(factor, v, eps=1e-6):
    """Central differences of the unwhitened error along each variable's tangent."""
    cols = []
    for key, dim in ((1, 3), (2, 2), (3, 2)):
        J = np.zeros((1, dim))
        for d in range(dim):
            e = np.zeros(dim)
            e[d] = eps
            dp = gtsam.VectorValues(); dm = gtsam.VectorValues()
            for k2, d2 in ((1, 3), (2, 2), (3, 2)):
                dp.insert(k2, e if k2 == key else np.zeros(d2))
                dm.insert(k2, -e if k2 == key else np.zeros(d2))
            ep = factor.unwhitenedError(v.retract(dp))
            em = factor.unwhitenedError(v.retract(dm))
            J[0, d] = (ep[0] - em[0]) / (2 * eps)
        cols.append(J)
    return cols


@pytest.mark.parametrize("trial", range(12))
def test_calibrated_range_jacobians_match_finite_differences(trial):
    pose = (RNG.uniform(-20, 20), RNG.uniform(-20, 20), RNG.uniform(-math.pi, math.pi))
    anchor = RNG.uniform(-30, 30, size=2)
    calib = (RNG.uniform(0.9, 1.1), RNG.uniform(-0.5, 0.5))
    offset = RNG.uniform(-1.5, 1.5, size=2)
    f = F.calibrated_range_factor(1, 2, 3, offset, 12.3, gtsam.noiseModel.Unit.Create(1))
    v = _values(pose, anchor, calib)
    lin = f.linearize(v)
    A, b = lin.jacobian()
    numeric = np.hstack(_numeric_jacobians(f, v))
    np.testing.assert_allclose(A, numeric, atol=1e-6, rtol=1e-6)
    # the error itself: scale * |sensor - anchor| + offset - z
    sensor = compose(np.array(pose), np.array([offset[0], offset[1], 0.0]))[:2]
    expected = calib[0] * np.linalg.norm(sensor - anchor) + calib[1] - 12.3
    assert f.unwhitenedError(v)[0] == pytest.approx(expected, abs=1e-9)


def test_range_factor_on_top_of_the_anchor_is_finite():
    f = F.calibrated_range_factor(1, 2, 3, (0.0, 0.0), 1.0, gtsam.noiseModel.Unit.Create(1))
    A, b = f.linearize(_values((1.0, 2.0, 0.3), (1.0, 2.0), (1.0, 0.0))).jacobian()
    assert np.all(np.isfinite(A)) and np.all(np.isfinite(b))


def test_unknown_kernel_is_refused():
    with pytest.raises(ValueError):
        F.range_noise(0.5, "welsch-ish", 1.0)


def test_motion_maths_matches_gtsam():
    for _ in range(20):
        a = np.array([*RNG.uniform(-5, 5, 2), RNG.uniform(-3, 3)])
        b = np.array([*RNG.uniform(-5, 5, 2), RNG.uniform(-3, 3)])
        ga, gb = gtsam.Pose2(*a), gtsam.Pose2(*b)
        c = ga.compose(gb)
        np.testing.assert_allclose(compose(a, b), [c.x(), c.y(), c.theta()], atol=1e-12)
        d = ga.between(gb)
        np.testing.assert_allclose(between(a, b), [d.x(), d.y(), d.theta()], atol=1e-12)
        np.testing.assert_allclose(adjoint(a), ga.AdjointMap(), atol=1e-12)
        i = ga.inverse()
        np.testing.assert_allclose(inverse(a), [i.x(), i.y(), i.theta()], atol=1e-12)


def test_composed_odometry_covariance_matches_sampling():
    """Composing steps with the adjoint rule gives the covariance Monte Carlo sees."""
    steps = [increment(OdometryEvent.unicycle(0.0, 0.3, 0.1))] * 10
    Q = np.diag([0.02 ** 2, 0.01 ** 2, 0.02 ** 2])
    inc = Increment()
    for s in steps:
        inc.add(s, Q)
    rng = np.random.default_rng(1)
    samples = []
    for _ in range(4000):
        p = gtsam.Pose2()
        for s in steps:
            noisy = gtsam.Pose2(*s).retract(rng.multivariate_normal(np.zeros(3), Q))
            p = p.compose(noisy)
        samples.append(gtsam.Pose2(*inc.pose).localCoordinates(p))
    emp = np.cov(np.array(samples).T)
    np.testing.assert_allclose(emp, inc.cov, rtol=0.15, atol=2e-5)


def test_calibration_step_recovers_scale_and_offset_and_downweights_outliers():
    from rosam.smoother.alternation import calibration_step, robust_weights
    rng = np.random.default_rng(3)
    d = rng.uniform(2.0, 40.0, 400)
    z = 1.07 * d + 0.15 + rng.normal(0, 0.05, 400)
    z[:20] += rng.uniform(1.0, 5.0, 20)  # NLOS: long ranges
    sigma = np.full(400, 0.05)
    calib = np.array([[1.0, 0.0]])
    for _ in range(20):  # IRLS from scale 1, offset 0
        calib, covs = calibration_step(d, z, sigma, np.zeros(400, int), "huber", 1.345,
                                       np.array([1.0, 0.0]), np.diag([0.2 ** 2, 1.0]), calib)
    assert calib[0, 0] == pytest.approx(1.07, abs=2e-3)
    assert calib[0, 1] == pytest.approx(0.15, abs=0.03)
    assert covs[0].shape == (2, 2) and np.all(np.linalg.eigvalsh(covs[0]) > 0)
    w = robust_weights(np.array([0.5, 1.345, 10.0]), "huber", 1.345)
    np.testing.assert_allclose(w, [1.0, 1.0, 0.1345])


def test_adjoint_inverse_is_the_adjoint_of_the_inverse():
    from rosam.smoother.motion import adjoint_inverse
    for _ in range(5):
        p = RNG.uniform(-3, 3, size=3)
        np.testing.assert_allclose(adjoint_inverse(p), adjoint(inverse(p)), atol=1e-12)


def test_a_fraction_of_a_unicycle_step_is_the_chord_of_the_partial_arc():
    full = increment(OdometryEvent.unicycle(0.0, 0.4, 0.3))
    half = interpolate_step(full, 0.5)
    np.testing.assert_allclose(half, increment(OdometryEvent.unicycle(0.0, 0.2, 0.15)), atol=1e-12)
    np.testing.assert_allclose(interpolate_step(full, 1.0), full, atol=1e-12)
    np.testing.assert_allclose(interpolate_step(full, 0.0), 0.0, atol=1e-12)
    # lateral motion keeps its share
    side = interpolate_step(np.array([0.0, 0.4, 0.0]), 0.25)
    np.testing.assert_allclose(side, [0.0, 0.1, 0.0], atol=1e-12)


def test_constant_velocity_factor_error_and_jacobians():
    poses = [(0.0, 0.0, 0.3), (0.8, 0.1, 0.5), (1.7, 0.3, -0.4)]
    f = F.constant_velocity_factor(1, 2, 3, 0.1, 0.12, 0.2, 0.05)
    v = gtsam.Values()
    for k, p in enumerate(poses, start=1):
        v.insert(k, gtsam.Pose2(*p))
    e = f.unwhitenedError(v)
    dv = (np.array(poses[2][:2]) - poses[1][:2]) / 0.12 - (np.array(poses[1][:2]) - poses[0][:2]) / 0.1
    np.testing.assert_allclose(e, [dv[0], dv[1], -0.9], atol=1e-12)
    lin = f.linearize(v)
    A, _ = lin.jacobian()
    sig = np.array([0.2, 0.2, 0.05])
    eps = 1e-6
    for k in (1, 2, 3):
        for d in range(3):
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            for k2 in (1, 2, 3):
                step = np.zeros(3)
                if k2 == k:
                    step[d] = eps
                plus.insert(k2, step)
                minus.insert(k2, -step)
            num = (f.unwhitenedError(v.retract(plus)) - f.unwhitenedError(v.retract(minus))) / (2 * eps)
            np.testing.assert_allclose(A[:, 3 * (k - 1) + d] * sig, num, atol=1e-6)
