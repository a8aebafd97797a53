"""The one guard between a source and the estimators: drops bad events, counts them.

Every source's events pass through ``checked_events`` (in the runner, the live loop, export
and calibrate), so a NaN, an implausible value (``rosam.core.validate``), a time going
backwards or an event repeated verbatim is handled in one place whatever the source.
"""
from __future__ import annotations

import math
from typing import Iterable, Iterator

from .events import Event, RangeEvent, event_key
from .source import Problems
from .validate import DEFAULT_LIMITS, DuplicateFilter, EventLimits, event_problem, range_sigma_problem


def checked_events(events: Iterable[Event], problems: Problems,
                   limits: EventLimits | None = None, with_keys: bool = False) -> Iterator:
    """The events that pass; with ``with_keys``, (event, ``event_key(event)``) pairs (the
    runner hashes the stream by those keys, the duplicate check needs them too)."""
    limits = limits or DEFAULT_LIMITS
    last_t = -math.inf
    duplicates = DuplicateFilter()
    for ev in events:
        problem = event_problem(ev, limits)
        if problem is not None:
            problems.add(*problem)
            continue
        if ev.t < last_t:
            problems.add("time going backwards",
                         f"dropped an event at t={ev.t:.6f} s, older than the last one at {last_t:.6f} s")
            continue
        key = event_key(ev) if with_keys or limits.drop_duplicates else None
        if limits.drop_duplicates and duplicates.seen(ev, key):
            problems.add("duplicate event", f"dropped an event repeated verbatim at t={ev.t:.6f} s "
                                            "(a doubled log line would count odometry twice)")
            continue
        if isinstance(ev, RangeEvent) and range_sigma_problem(ev, limits):
            problems.add("invalid range sigma", f"ignored range sigma {ev.sigma!r} at t={ev.t:.3f} (not a "
                         f"number >= input.min_range_sigma_m = {limits.min_range_sigma_m:g} m)")
            ev = RangeEvent(ev.t, ev.anchor, ev.range, None, ev.tag)
            key = event_key(ev) if with_keys else None
        last_t = ev.t
        yield (ev, key) if with_keys else ev
