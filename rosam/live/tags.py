"""Which tags of a stream feed the estimators, and whose the odometry is.

A UWB stream can carry several tags' ranges (TREK1000, LinkTrack and Makerfabs AT reports name
the tag that measured each range). ``TagFilter`` keeps every tag by default, each range naming
its tag (``RangeEvent.robot``): a live stream does not name its tags up front, so a tag is
estimated from the moment its first range arrives. ``live.tag`` (``--tag ID``) keeps that one
tag, ``live.tags`` (``--tags A,B``) those tags; the others' ranges are counted and left out.
A tag is its id: two radios that say the same id are one tag to rosam, as to the device.

The odometry port's lines name no robot. In a stream whose ranges name their tag, odometry
belongs to one tag (``live.odom_tag``, else the followed tag, else the first of ``live.tags``,
else the first tag seen). Until the first range says whether the stream names tags at all,
odometry waits here (the estimators start at the first range anyway); a stream whose ranges
name none keeps its odometry unnamed, as before.

A tag that gives no range for ``live.tag_silent_s`` while the stream goes on is said once (and
counted), and said again when it is back: its estimate is then as old as its last range.
"""
from __future__ import annotations

import dataclasses
from collections import Counter

from rosam.core.events import Event, OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.source import Problems


class TagFilter:
    """Every tag's ranges, or those of ``wanted`` (one id or several); ``seen`` the tags met,
    in order; ``others`` the ranges left out per tag."""

    def __init__(self, live, problems: Problems, notice, announce: bool = False):
        wanted = [live.tag] if live.tag is not None else list(live.tags or [])
        self.wanted: list[str] | None = [str(w) for w in wanted] or None
        self.odom_tag: str | None = live.odom_tag
        self.silent_s: float = live.tag_silent_s
        self.problems, self.notice, self.announce = problems, notice, announce
        self.others: Counter[str] = Counter()
        self.seen: dict[str, None] = {}
        self.named: bool | None = None  # do the ranges name their tag? None: no range yet
        self._held: list[Event] = []  # odometry before the first range
        self._last: dict[str, float] = {}  # tag -> stamp of its last range
        self._silent: set[str] = set()
        self.silences: Counter[str] = Counter()

    @property
    def lead(self) -> str | None:
        """The tag the odometry and ``--start-pose`` belong to (None: the stream names none)."""
        if self.named is False:
            return None
        if self.odom_tag is not None:
            return self.odom_tag
        if self.wanted:
            return self.wanted[0]
        return next(iter(self.seen), None)

    @property
    def up_front(self) -> list[str] | None:
        """The tags named before the stream, for the estimators' joint form (two or more)."""
        return self.wanted if self.wanted is not None and len(self.wanted) > 1 else None

    def keep(self, events: list[Event], t: float | None = None) -> list[Event]:
        """The UWB events to estimate (held odometry first, once the first range decides whose)."""
        out: list[Event] = []
        for e in events:
            kept = not isinstance(e, (RangeEvent, RobotRangeEvent)) or e.robot is None or self._kept(e)
            if isinstance(e, RangeEvent) and self.named is None:
                self.named = e.robot is not None
                out += self._release()
            if kept:
                out.append(e)
        if t is not None and self.named:
            self._watch_silence(t)
        return out

    def own(self, events: list[Event]) -> list[Event]:
        """Odometry events named for their tag, or held until the first range says whose."""
        if self.named is False or all(not isinstance(e, OdometryEvent) or e.robot is not None for e in events):
            return events
        if self.named is None:  # no range yet: whether the stream names tags is not known
            self._held += events
            return []
        tag = self.lead
        return [dataclasses.replace(e, robot=tag) if isinstance(e, OdometryEvent) and e.robot is None else e
                for e in events]

    def finish(self) -> list[Event]:
        """The stream ended: odometry still waiting for a range goes on unnamed."""
        if self.named is None:
            self.named = False
        return self._release()

    def _release(self) -> list[Event]:
        held, self._held = self._held, []
        return self.own(held) if held else []

    def _kept(self, e) -> bool:
        ids: list[str] = [e.robot] + ([e.other] if isinstance(e, RobotRangeEvent) else [])
        out = [i for i in ids if self.wanted is not None and i not in self.wanted]
        for i in ids:
            if i not in self.seen and i not in out:
                self._new(i, e.t)
        if isinstance(e, RangeEvent) and not out:
            self._last[ids[0]] = e.t
        for i in out:
            if not self.others[i]:
                self.notice(f"ranges of tag {i} are left out: following tag {', '.join(self.wanted or [])}")
            self.others[i] += 1
            self.problems.add("ranges from another tag",
                              f"left out a range of tag {i} (following tag {', '.join(self.wanted or [])})")
        return not out

    def _new(self, tag: str, t: float) -> None:
        self.seen[tag] = None
        if not self.announce:
            return
        if len(self.seen) == 1:
            how = "following it" if self.wanted else "following every tag (--tag ID follows one)"
            self.notice(f"tag {tag}: its ranges name it; {how}")
        else:
            self.notice(f"tag {tag} appeared: estimated from now on ({len(self.seen)} tags: {', '.join(self.seen)})")

    def _watch_silence(self, t: float) -> None:
        if self.silent_s <= 0:
            return
        for tag, last in self._last.items():
            quiet = t - last > self.silent_s
            if quiet and tag not in self._silent:
                self._silent.add(tag)
                self.silences[tag] += 1
                if self.announce:
                    self.notice(f"tag {tag} silent for {t - last:.1f} s: its pose is held at its last range")
            elif not quiet and tag in self._silent:
                self._silent.discard(tag)
                if self.announce:
                    self.notice(f"tag {tag} is back")
