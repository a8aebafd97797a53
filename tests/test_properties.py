"""Property: on any plausible event stream (what the stream guard lets through), both
estimators never raise, never emit NaN or inf, and never block longer than a generous bound
on one event. Streams are random (hypothesis, derandomized so CI sees the same examples):
anchors near or far, ranges noisy or nonsense-but-plausible, odometry present or not, bursts
at one time stamp, long gaps, known anchors or none."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rosam.config import Config
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import EstimatorContext, KnownAnchor, Problems
from rosam.core.stream import checked_events
from rosam.estimators import make_estimator

ESTIMATORS = ["rosam", "ekf"]
PER_EVENT_S = 5.0  # generous: the smoother's start-up batch is the longest single call (~0.3 s)

_finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def streams(draw):
    n_anchors = draw(st.integers(1, 6))
    anchors = [(draw(st.floats(-50, 50, **_finite)), draw(st.floats(-50, 50, **_finite))) for _ in range(n_anchors)]
    odometry = draw(st.booleans())
    n = draw(st.integers(1, 800))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    pose = np.zeros(3)
    t, events = 0.0, []
    steps = ([0.0, 0.01, 0.05, 0.1, 2.0, 30.0], [0.1, 0.3, 0.3, 0.25, 0.04, 0.01]) if draw(st.booleans()) \
        else ([0.0, 0.01, 0.05], [0.1, 0.6, 0.3])  # gaps, or a dense stream that starts the smoother
    for _ in range(n):
        t += float(rng.choice(steps[0], p=steps[1]))
        if odometry and rng.random() < 0.35:
            d, dh = float(rng.normal(0.04, 0.05)), float(rng.normal(0.0, 0.1))
            pose = pose + [d * math.cos(pose[2]), d * math.sin(pose[2]), dh]
            events.append(OdometryEvent.unicycle(t, d, dh))
            continue
        j = int(rng.integers(n_anchors))
        true = math.hypot(pose[0] - anchors[j][0], pose[1] - anchors[j][1])
        r = true + float(rng.normal(0, 0.1)) if rng.random() < 0.8 else float(rng.uniform(0, 200))
        sigma = None if rng.random() < 0.9 else float(rng.choice([1e-6, 0.1, 50.0]))
        events.append(RangeEvent(t, str(j), max(r, 0.0), sigma))
    known = draw(st.sampled_from([0, 1, 3]))
    known_anchors = tuple(KnownAnchor(str(j), *anchors[j], float(draw(st.sampled_from([0.0, 0.1, 5.0]))))
                          for j in range(min(known, n_anchors)))
    start = draw(st.sampled_from([None, (0.0, 0.0, 0.0)]))
    return events, EstimatorContext(start_pose=start, known_anchors=known_anchors, finite=True)


def _finite_estimate(est) -> bool:
    if est is None:
        return True
    parts = [np.asarray(est.pose, dtype=float)]
    if est.cov is not None:
        parts.append(np.asarray(est.cov, dtype=float))
    for a in est.anchors.values():
        parts.append(np.asarray(a.xy, dtype=float))
        if a.cov is not None:
            parts.append(np.asarray(a.cov, dtype=float))
    return all(np.all(np.isfinite(p)) for p in parts)


@pytest.mark.parametrize("name", ESTIMATORS)
@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams())
def test_estimator_never_raises_never_nan_never_blocks(name, case):
    events, context = case
    config = Config()
    config.rosam.refine.max_linearisations = 1_000_000  # bound the final batch (work: the same on any machine)
    est = make_estimator(name, config, context)
    for ev in checked_events(events, Problems()):
        t0 = time.perf_counter()
        est.process(ev)
        e = est.estimate()
        dt = time.perf_counter() - t0
        assert dt < PER_EVENT_S, f"{name}: {dt:.2f} s on one event at t={ev.t}"
        assert _finite_estimate(e), f"{name}: non-finite estimate after t={ev.t}"
    est.finish()
    traj = est.final_trajectory()
    assert np.all(np.isfinite(traj.poses)), f"{name}: non-finite final trajectory"
    assert _finite_estimate(est.estimate())
