"""The one event validator (rosam.core.validate): what the stream guard drops, and the
smaller per-event check an estimator runs itself (``usable``: no plausibility limits, which
are the stream's [input] settings)."""
from __future__ import annotations

import math

import pytest

from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.validate import event_problem, usable

NAN, INF = math.nan, math.inf
BAD = [RangeEvent(NAN, "a", 1.0), RangeEvent(1.0, "a", -1.0), RangeEvent(1.0, "a", INF), RangeEvent(1.0, "", 1.0),
       RangeEvent(1.0, "a", True), RangeEvent(1.0, "a", "4.2"), RangeEvent(1.0, "a", 1.0, sigma=0.0),
       RangeEvent(1.0, "a", 1.0, sigma=NAN), OdometryEvent(1.0, NAN, 0.0, 0.0), OdometryEvent(1.0, 0.0, 0.0, INF),
       OdometryEvent(1.0, 0.1, 0.0, 0.0, cov=((1.0, 0, 0), (0, NAN, 0), (0, 0, 1.0))), "not an event"]


@pytest.mark.parametrize("ev", BAD, ids=range(len(BAD)))
def test_unusable_events_are_refused(ev):
    assert not usable(ev)


def test_usable_events_pass_and_plausibility_limits_are_the_streams_alone():
    far = RangeEvent(1.0, "a", 1.0e6)  # implausible for the default [input] limits ...
    assert event_problem(far)[0] == "implausible range"
    assert usable(far)  # ... which a user may have loosened: the estimator does not re-apply them
    assert usable(RangeEvent(1.0, "a", 0.0, sigma=0.1, robot="t1"))
    assert usable(OdometryEvent(2, 0.1, 0, -0.01, cov=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 1e-5))))
    assert event_problem(OdometryEvent(1.0, 1e3, 0.0, 0.0))[0] == "implausible odometry"
    assert usable(OdometryEvent(1.0, 1e3, 0.0, 0.0))
