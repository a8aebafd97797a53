"""The EKF's faster parts (issue 26) compute what the plain ones did, to the bit."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ekf_baseline.running_sigma import RunningRangeSigma
from rosam.core.range_noise import AdaptiveRangeSigma

_values = st.floats(-50.0, 50.0, allow_nan=False) | st.sampled_from([0.0, 1.0, -1.0, float("nan"), float("inf")])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(_values, st.floats(0.0, 5.0) | st.just(0.0)), min_size=0, max_size=400),
       st.integers(1, 80), st.booleans())
def test_running_range_sigma_equals_the_window_medians_bit_for_bit(pairs, window, enabled):
    plain = AdaptiveRangeSigma(0.3, window, 0.01, 10.0, enabled)
    fast = RunningRangeSigma(0.3, window, 0.01, 10.0, enabled)
    for y, hph in pairs:
        plain.add(y, hph)
        fast.add(y, hph)
        assert fast.sigma == plain.sigma and fast.samples == plain.samples


def test_running_range_sigma_on_a_long_seeded_stream_with_repeats():
    rng = np.random.default_rng(5)
    plain, fast = AdaptiveRangeSigma(0.5, 200, 0.03, 5.0), RunningRangeSigma(0.5, 200, 0.03, 5.0)
    for k in range(5000):
        y = float(np.round(rng.normal(0, 0.2), 2))  # quantised: many equal values enter and leave
        hph = float(rng.choice([0.001, 0.002, rng.uniform(0, 0.01)]))
        plain.add(y, hph)
        fast.add(y, hph)
        assert fast.sigma == plain.sigma, k


def test_the_diagonal_view_writes_through_whatever_the_layout():
    from ekf_baseline.filter import diagonal

    rng = np.random.default_rng(1)
    for A in (rng.normal(size=(5, 5)), np.asfortranarray(rng.normal(size=(5, 5))), rng.normal(size=(5, 5)).T):
        want = A.copy()
        want[np.diag_indices(5)] += 1.5
        diagonal(A)[...] += 1.5
        assert np.array_equal(A, want)


def test_predict_and_update_are_the_same_on_a_fortran_ordered_covariance():
    from ekf_baseline.filter import KalmanFilter

    rng = np.random.default_rng(2)
    M = rng.normal(size=(9, 9))
    P = M @ M.T + 9 * np.eye(9)
    kfs = [KalmanFilter(rng.normal(size=9) * 0 + 1.0, P, q=np.full(9, 1e-3)) for _ in range(2)]
    kfs[1].P = np.asfortranarray(kfs[1].P)
    for kf in kfs:
        kf.lock(6)
        kf.predict(np.array([1.0, 2.0, 0.3, 0.5, 0.1]), 0.01, -0.02, 2.0, np.eye(3) * 1e-4, cv=(0.1, 0.2, 0.05))
        kf.update(np.array([0, 1, 7, 8]), np.array([0.6, 0.8, -0.6, -0.8]), 0.05, 0.01)
        assert kf.is_definite()
    assert np.array_equal(kfs[0].P, kfs[1].P) and np.array_equal(kfs[0].x, kfs[1].x)
