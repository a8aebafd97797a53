import math

import numpy as np
import pytest

from rosam.core.estimator import AnchorEstimate, Estimate, RangeCalibration
from rosam.core.events import RangeEvent
from rosam.core.source import GroundTruth
from rosam.core.trajectory import Trajectory
from rosam.metrics import (align_rigid_2d, anchor_errors, ate, endpoint_error, latency_ms,
                           range_residuals, rmse)


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _circle(n=200):
    t = np.linspace(0, 100, n)
    poses = np.column_stack([5 * np.cos(t / 10), 3 * np.sin(t / 10), t / 10 + math.pi / 2])
    return Trajectory(t, poses)


def test_rotated_shifted_copy_has_zero_aligned_ate():
    gt_traj = _circle()
    R, s = _rot(0.7), np.array([3.0, -2.0])
    moved = Trajectory(gt_traj.t, np.column_stack([gt_traj.xy @ R.T + s, gt_traj.poses[:, 2]]))
    gt = GroundTruth(gt_traj)
    value, T = ate(moved, gt)
    assert value < 1e-9
    assert abs(T.angle + 0.7) < 1e-9
    unaligned, _ = ate(moved, gt, align=False)
    assert unaligned > 1.0


def test_alignment_does_not_fit_scale():
    gt_traj = _circle()
    scaled = Trajectory(gt_traj.t, np.column_stack([gt_traj.xy * 1.1, gt_traj.poses[:, 2]]))
    value, _ = ate(scaled, GroundTruth(gt_traj))
    assert value > 0.1  # a 10 % scale error must show


def test_known_offset_gives_that_ate_when_unaligned():
    gt_traj = _circle()
    shifted = Trajectory(gt_traj.t, gt_traj.poses + [0.3, 0.4, 0.0])
    value, _ = ate(shifted, GroundTruth(gt_traj), align=False)
    assert value == pytest.approx(0.5)


def test_align_reflection_is_not_allowed(rng):
    a = rng.normal(size=(50, 2))
    b = a * [1, -1]  # a mirror image cannot be reached by a rotation
    T = align_rigid_2d(a, b)
    assert np.linalg.det(T.R) == pytest.approx(1.0)
    assert rmse(T.apply(a) - b) > 0.1


def test_ate_uses_gt_interpolated_at_estimate_times_and_valid_from():
    gt_traj = Trajectory([0, 10], [[0, 0, 0], [10, 0, 0]])
    est = Trajectory([2.5, 5.0, 7.5], [[2.5, 0, 0], [5, 0, 0], [7.5, 1, 0]])
    v, _ = ate(est, GroundTruth(gt_traj, valid_from=6.0), align=False)
    assert v == pytest.approx(1.0)  # only the pose at 7.5 counts


def test_anchor_errors_use_trajectory_alignment():
    T_angle = 0.3
    R = _rot(T_angle)
    gt = GroundTruth(_circle(), anchors={"a": (1.0, 2.0), "b": (-3.0, 0.5)})
    # the estimated map is the true one rotated by -0.3 about the origin: aligned error 0
    anchors = {k: AnchorEstimate(np.array(v) @ R) for k, v in gt.anchors.items()}
    from rosam.metrics import Rigid2D

    errs = anchor_errors(anchors, gt, Rigid2D(R, np.zeros(2)))
    assert max(errs.values()) < 1e-12


def test_endpoint_error():
    gt_traj = _circle()
    est = Trajectory(gt_traj.t, gt_traj.poses.copy())
    est.poses[-1, :2] += [0.0, 0.2]
    from rosam.metrics import Rigid2D

    assert endpoint_error(est, GroundTruth(gt_traj), Rigid2D.identity()) == pytest.approx(0.2)


def test_range_residuals_apply_calibration():
    traj = Trajectory([0, 1], [[0, 0, 0], [1, 0, 0]])
    est = Estimate(1.0, np.zeros(3), anchors={"A": AnchorEstimate(np.array([0.0, 3.0]))},
                   calibration=RangeCalibration(scale=1.1, offset=0.2))
    ranges = [RangeEvent(0.0, "A", 1.1 * 3.0 + 0.2), RangeEvent(0.5, "A", 1.1 * math.hypot(0.5, 3) + 0.7),
              RangeEvent(0.5, "unknown", 4.0)]
    res = range_residuals(traj, est, ranges)
    assert res == pytest.approx([0.0, 0.5])


def test_latency_percentiles():
    lat = latency_ms([0.001] * 99 + [0.1])
    assert lat["p50"] == pytest.approx(1.0)
    assert lat["max"] == pytest.approx(100.0)
    assert latency_ms([])["p99"] is None
