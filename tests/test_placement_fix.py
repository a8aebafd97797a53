"""Placement's position fix (rosam.core.placement): the fix on the newest ranges that give one,
found from the newest back, is the one a StartFinder fed every range in turn ends with."""
from __future__ import annotations

import numpy as np

from rosam.core.events import RangeEvent
from rosam.core.placement import Placement
from rosam.core.trilateration import StartFinder


def _forward(anchors, rs, window_s, sigma):
    finder, fix = StartFinder(anchors, window_s=window_s, range_sigma=sigma), None
    for t, a, z, _ in rs:
        f = finder.add(RangeEvent(t, a, z))
        fix = f if f is not None else fix
    return fix


def test_newest_fix_is_the_forward_scans_last_fix():
    rng = np.random.default_rng(4)
    for trial in range(6):
        anchors = {str(i): tuple(rng.uniform(-10, 10, 2)) for i in range(4)}
        if trial % 2:  # nearly on a line: some windows give no fix (a mirror), the search goes back
            anchors = {k: (v[0], 0.01 * v[1]) for k, v in anchors.items()}
        rs, t, pos = [], 0.0, rng.uniform(-5, 5, 2)
        for _ in range(40):
            t += rng.uniform(0.05, 0.3)
            pos = pos + rng.normal(0, 0.05, 2)
            a = str(rng.integers(0, 4 if trial != 4 else 2))  # trial 4: two anchors only, no fix
            z = float(np.hypot(*(pos - np.array(anchors[a]))) + rng.normal(0, 0.05))
            rs.append((t, a, z, np.zeros(3)))
        pl = Placement(span_s=30.0, fix_window_s=2.0, heading_sigma=0.1)
        got, want = pl._newest_fix(anchors, rs, 0.05), _forward(anchors, rs, 2.0, 0.05)
        if want is None:
            assert got is None
        else:
            np.testing.assert_array_equal(got.xy, want.xy)
            np.testing.assert_array_equal(got.cov, want.cov)
