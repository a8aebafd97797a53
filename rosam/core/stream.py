"""The one guard between a source and the estimators: drops bad events, counts them.

Every source's events pass through ``checked_events`` (in the runner, the live loop, export
and calibrate), so a NaN, an implausible value (``rosam.core.validate``), a bad stamp, a range
that jumps (``RangeSteps``) or an event repeated verbatim is handled in one place whatever
the source.

Time order: an event older than the last one passed is dropped ("time going backwards").
A jump forward of more than ``input.max_time_jump_s`` is held on probation: if an event then
comes that goes on from before the jump, the events after the jump were the bad stamps and
are dropped ("time jump"); once ``input.max_time_jump_events`` events agree with the jump, or
the stream ends, it was a real gap and they pass (a lone last event past a jump does not). One event stamped 1e9 mid-log used to make
every later event look older and cost 81 % of the log; now it costs itself.
"""
from __future__ import annotations

import dataclasses

import math
from typing import Iterable, Iterator

from .events import Event, RangeEvent, RobotRangeEvent, event_key
from .source import Problems
from .validate import DEFAULT_LIMITS, DuplicateFilter, EventLimits, event_problem, range_sigma_problem


class TimeOrder:
    """Events in, the ones in time order out (see the module's docstring)."""

    def __init__(self, problems: Problems, max_jump_s: float, max_held: int):
        self.problems, self.max_jump_s, self.max_held = problems, max_jump_s, max_held
        self.last = -math.inf
        self.held: list[Event] = []  # the events since a jump forward, while on probation

    def push(self, ev: Event) -> tuple | list:
        """The events ``ev`` releases, in order (none, itself, or a held run)."""
        t = ev.t
        if not self.held:
            if t < self.last:
                return self._backwards(ev, self.last)
            if t - self.last > self.max_jump_s:  # also the first event: nothing before to check it
                self.held = [ev]
                return ()
            self.last = t
            return (ev,)
        if t - self.held[-1].t > self.max_jump_s:  # a new jump: the run held so far had followers
            out = self._release()
            self.held = [ev]
            return out
        if t >= self.held[-1].t:
            self.held.append(ev)
            return self._release() if len(self.held) > self.max_held else ()
        jumped = self.held[0].t
        if t >= self.last and jumped - t > self.max_jump_s:
            self._jump(self.held, t)  # ev goes on from before the jump: the jump was the bad stamp
            self.held = []
            return self.push(ev)
        return self._backwards(ev, self.held[-1].t)

    def flush(self) -> list:
        """At the stream's end: a held run passes, except a lone event past the jump, which
        nothing agrees with (one bad last stamp made "1000000000 s of data"); one event at most."""
        if len(self.held) == 1 and self.last > -math.inf:
            self._jump(self.held, self.last)
            self.held = []
        return self._release()

    def _jump(self, dropped, ref: float) -> None:
        for h in dropped:
            self.problems.add("time jump", f"dropped an event at t={h.t:.6f} s, {h.t - ref:.6g} s ahead of "
                              f"the events around it (input.max_time_jump_s = {self.max_jump_s:g})")

    def _release(self) -> list:
        out, self.held = self.held, []
        if out:
            self.last = out[-1].t
        return out

    def _backwards(self, ev: Event, last: float) -> tuple:
        self.problems.add("time going backwards",
                          f"dropped an event at t={ev.t:.6f} s, older than the last one at {last:.6f} s")
        return ()


class RangeSteps:
    """Ranges to one anchor cannot change faster than anything moves: a range further from
    the anchor's last accepted one than ``input.max_range_step_m`` plus
    ``input.max_range_rate_mps`` per second since is a corrupt reading ("range jump"); 9999 m
    among 3 m ranges, under max_range_m, were taken. Three such ranges in a row that agree with
    each other are the anchor's new distance (a wrong first range, a moved anchor): they pass."""

    AGREE = 3

    def __init__(self, problems: Problems, step_m: float, rate_mps: float):
        self.problems, self.step_m, self.rate_mps = problems, step_m, rate_mps
        self.last: dict = {}  # (tag, anchor) -> (t, range) last accepted
        self.pending: dict = {}  # (tag, anchor) -> (t, range, count) jumped ranges that agree

    def ok(self, ev: RangeEvent) -> bool:
        key = (ev.robot, ev.anchor)
        last = self.last.get(key)
        if last is None or self._near(last, ev):
            self.last[key] = (ev.t, ev.range)
            self.pending.pop(key, None)
            return True
        p = self.pending.get(key)
        n = p[2] + 1 if p is not None and self._near(p, ev) else 1
        if n >= self.AGREE:
            self.last[key] = (ev.t, ev.range)
            del self.pending[key]
            return True
        self.pending[key] = (ev.t, ev.range, n)
        self.problems.add("range jump", f"dropped range {ev.range:g} m to anchor {ev.anchor} at t={ev.t:.3f}: "
                          f"{abs(ev.range - last[1]):g} m from its last ({last[1]:g} m, {ev.t - last[0]:.3g} s "
                          f"before; input.max_range_step_m = {self.step_m:g}, max_range_rate_mps = "
                          f"{self.rate_mps:g})")
        return False

    def _near(self, ref, ev: RangeEvent) -> bool:
        return abs(ev.range - ref[1]) <= self.step_m + self.rate_mps * (ev.t - ref[0])


def checked_events(events: Iterable[Event], problems: Problems,
                   limits: EventLimits | None = None, with_keys: bool = False) -> Iterator:
    """The events that pass; with ``with_keys``, (event, ``event_key(event)``) pairs (the
    runner hashes the stream by those keys, the duplicate check needs them too)."""
    limits = limits or DEFAULT_LIMITS
    order = TimeOrder(problems, limits.max_time_jump_s, limits.max_time_jump_events)
    duplicates = DuplicateFilter()
    steps = RangeSteps(problems, limits.max_range_step_m, limits.max_range_rate_mps)

    def passed(ev):
        key = event_key(ev) if with_keys or limits.drop_duplicates else None
        if limits.drop_duplicates and duplicates.seen(ev, key):
            problems.add("duplicate event", f"dropped an event repeated verbatim at t={ev.t:.6f} s "
                                            "(a doubled log line would count odometry twice)")
            return None
        if isinstance(ev, RangeEvent) and not steps.ok(ev):
            return None
        if isinstance(ev, (RangeEvent, RobotRangeEvent)) and range_sigma_problem(ev, limits):
            problems.add("invalid range sigma", f"ignored range sigma {ev.sigma!r} at t={ev.t:.3f} (not a "
                         f"number >= input.min_range_sigma_m = {limits.min_range_sigma_m:g} m)")
            ev = dataclasses.replace(ev, sigma=None)  # its tag and signal kept
            key = event_key(ev) if with_keys else None
        return (ev, key) if with_keys else ev

    for ev in events:
        problem = event_problem(ev, limits)
        if problem is not None:
            problems.add(*problem)
            continue
        for out in order.push(ev):
            out = passed(out)
            if out is not None:
                yield out
    for out in order.flush():
        out = passed(out)
        if out is not None:
            yield out
