"""The one heading-from-motion procedure (rosam.core.heading), used by the EKF's start hold
and the smoother's start-up: a sideways platform, an error of the start fix (the pivot), a
multipath range, and too little data."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rosam.core.events import OdometryEvent
from rosam.core.heading import HeadingFromMotion, heading_from_ranges

ANCHORS = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])


def _drive(heading, start, n=60, step=(0.05, 0.0), noise=0.03, seed=0):
    """(sensor positions dead-reckoned with heading 0 from ``start``, anchor of each range,
    ranges measured on the true path that started at ``heading``)."""
    rng = np.random.default_rng(seed)
    body = np.cumsum(np.tile(step, (n, 1)), axis=0) + 0.3 * np.column_stack([np.zeros(n), np.sin(np.arange(n) / 9.0)])
    c, s = math.cos(heading), math.sin(heading)
    true = start + body @ np.array([[c, -s], [s, c]]).T
    a = ANCHORS[np.arange(n) % 4]
    z = np.linalg.norm(true - a, axis=1) + rng.normal(0.0, noise, n)
    return start + body, a, z


@pytest.mark.parametrize("heading", [0.0, 1.2, -2.5, math.pi - 0.05])
def test_heading_from_ranges_recovers_any_heading(heading):
    start = np.array([3.0, 4.0])
    at, a, z = _drive(heading, start)
    h, sigma = heading_from_ranges(start, at, a, z, 0.03)
    assert abs(math.remainder(h - heading, 2 * math.pi)) < 0.03
    assert 0.0 < sigma < 0.05


def test_an_error_of_the_start_fix_does_not_turn_into_a_heading_error():
    # The pivot is 0.3 m off: turning the path about it alone explains the ranges best at a
    # wrong heading (about 0.1 rad here); letting the path shift too removes that.
    start = np.array([3.0, 4.0])
    at, a, z = _drive(0.7, start, n=40)
    off = np.array([0.2, -0.22])
    h, _ = heading_from_ranges(start + off, at + off, a, z, 0.03)
    assert abs(h - 0.7) < 0.02


def test_a_multipath_range_does_not_turn_the_answer():
    start = np.array([3.0, 4.0])
    at, a, z = _drive(-1.0, start)
    z[::7] += 6.0
    h, _ = heading_from_ranges(start, at, a, z, 0.03)
    assert abs(h + 1.0) < 0.03


def test_too_few_ranges_give_none():
    assert heading_from_ranges([0.0, 0.0], np.zeros((2, 2)), ANCHORS[:2], [1.0, 2.0], 0.1) is None


def test_heading_from_motion_for_a_sideways_platform():
    # The platform moves along its body y (left): its fixes move along the map's +x, so it
    # started facing -y (heading -pi/2).
    h = HeadingFromMotion(baseline_m=1.5, range_sigma=0.03)
    start = np.array([2.0, 5.0])
    for k in range(40):
        h.add_odometry(OdometryEvent(0.1 * k, 0.0, 0.05, 0.0))
        xy = start + [0.05 * (k + 1), 0.0]
        h.add_range(ANCHORS[k % 4], float(np.linalg.norm(xy - ANCHORS[k % 4])))
    assert h.estimate(start, 0.01 * np.eye(2), start + [1.0, 0.0], 0.01 * np.eye(2)) is None  # not far yet
    heading, sigma = h.estimate(start, 0.01 * np.eye(2), start + [2.0, 0.0], 0.01 * np.eye(2))
    assert heading == pytest.approx(-0.5 * math.pi, abs=1e-3) and 0.05 <= sigma < 0.2
