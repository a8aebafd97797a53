"""The refine's graph without Python factors (issue 23's cost; refine.py, graph.motion_graph's
``native``) is the exact cost: ranges between robots through a stand-in pose, constant-velocity
factors linearised at the estimate and re-made where they drift from their exact cost."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from rosam.smoother import factors as F
from rosam.smoother.graph import X, Y, BetweenRecord, Log, RobotRangeRecord, motion_graph
from rosam.smoother.refine import NativeMotion


class _Track:
    def __init__(self, poses):
        self.kf_pose = poses
        self.start = poses[0]
        self.start_cov = np.eye(3) * 1e-4


class _Anchors:
    prior: dict = {}
    index: dict = {}


def _scene(seed=0, n=12):
    rng = np.random.default_rng(seed)
    poses = np.cumsum(np.column_stack([np.full(n, 0.5), rng.normal(0, 0.1, n), rng.normal(0, 0.05, n)]), axis=0)
    log = Log(keep=True)
    for j in range(2, n):  # constant-velocity factors on keyframes j-2, j-1, j
        log.betweens.append(BetweenRecord(j - 1, j, np.zeros(3), np.eye(3), cv=(j - 2, 0.5, 0.7, 0.3, 0.05)))
    noise = F.range_noise(0.1, "huber", 1.345)
    for k in range(0, n - 3, 3):  # ranges between "robots" k and k+3, both ends off their keyframes
        log.robot_ranges.append(RobotRangeRecord(k, rng.normal(0, 0.3, 2), k + 3, rng.normal(0, 0.3, 2),
                                                 2.0 + rng.random(), 0.1, float(k), noise))
    return _Track(poses), log


def _values(poses):
    v = gtsam.Values()
    for i, p in enumerate(poses):
        v.insert(X(i), gtsam.Pose2(*p))
    return v


def test_the_native_motion_graph_has_the_exact_cost_at_its_linearisation_point():
    track, log = _scene()
    exact = motion_graph(track, log, _Anchors())
    v = _values(track.kf_pose)
    native = motion_graph(track, log, _Anchors(), native=v)
    assert v.exists(Y(0))  # the stand-in of the first range's far end
    types = {type(native.at(i)).__name__ for i in range(native.size())}
    assert "CustomFactor" not in types and "LinearContainerFactor" in types
    assert native.error(v) == pytest.approx(exact.error(v), rel=1e-9, abs=1e-9)


def test_native_motion_gap_is_the_linear_models_drift_and_re_linearising_closes_it():
    track, log = _scene(seed=1)
    exact = motion_graph(track, log, _Anchors())
    v = _values(track.kf_pose)
    nm = NativeMotion(track, log, _Anchors())
    g0 = nm(v)
    moved = _values(track.kf_pose + np.random.default_rng(2).normal(0, [0.05, 0.05, 0.2], track.kf_pose.shape))
    for k in range(len(log.robot_ranges)):  # the stand-ins as they are, for the exact cost's ranges
        moved.insert(Y(k), v.atPose2(Y(k)))
    cv = gtsam.NonlinearFactorGraph()
    for rec in log.betweens:
        cv.add(F.constant_velocity_factor(X(rec.cv[0]), X(rec.i), X(rec.j), *rec.cv[1:]))
    lin = gtsam.NonlinearFactorGraph()
    for i in range(g0.size()):
        if type(g0.at(i)).__name__ == "LinearContainerFactor":
            lin.add(g0.at(i))
    assert nm.gap(moved) == pytest.approx(cv.error(moved) - lin.error(moved), rel=1e-9)
    assert abs(nm.gap(moved)) > 1e-3  # the move was big enough to tell
    nm(moved)  # re-made where drifted
    assert abs(nm.gap(moved)) < 1e-6 * cv.error(moved) + 1e-6
