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
