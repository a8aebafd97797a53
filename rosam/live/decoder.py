"""Raw chunks from the ports -> events, the one place live runs, replays and captures share.

The live reader threads, the recording replay and the capture reader all call
``StreamDecoder.decode`` with (t, port, bytes) chunks, so the same bytes give the same events.
Known anchors for the estimators are fixed when the first range appears (``anchors_at_start``):
the anchors file plus whatever positions the device announced up to then (DWM1001 lines carry
them in the same line as the ranges); later announcements are counted, not used.

Two things no estimator should have to know are settled here. Tags: a stream can carry several
tags' ranges; one tag is kept (``live.tag``, else the first seen) and the others' ranges are
counted, or, for a reader that asks (``every_tag``: a capture), every tag is kept. Silence: a UWB stream that gives no range for ``live.silent_bytes`` is reported while
it happens, with the format tried and a sample of what arrived (no silent zeros).
"""
from __future__ import annotations

from collections import Counter

from rosam.core.events import Event, RangeEvent
from rosam.core.source import KnownAnchor, Problems
from rosam.live.config import LiveConfig
from rosam.live.formats import make_odometry_parser, make_parser

UWB, ODOM = "uwb", "odom"


class TagFilter:
    """One tag's ranges (``wanted``, else the first seen), or with ``every`` and no tag wanted,
    every tag's; ``seen`` the tags met, in order."""

    def __init__(self, wanted: str | None, problems: Problems, notice, every: bool = False):
        self.chosen = wanted
        self.every = every and wanted is None
        self.problems, self.notice = problems, notice
        self.others: Counter[str] = Counter()
        self.seen: dict[str, None] = {}

    def keep(self, events: list[Event]) -> list[Event]:
        out = []
        for e in events:
            if isinstance(e, RangeEvent) and e.robot is not None:
                self.seen.setdefault(e.robot)
                if self.every:
                    out.append(e)
                    continue
                if self.chosen is None:
                    self.chosen = e.robot
                    self.notice(f"following tag {e.robot}, the first seen (--tag ID, or ?tag=ID on a capture, picks another)")
                if e.robot != self.chosen:
                    if not self.others[e.robot]:
                        self.notice(f"ranges of tag {e.robot} are left out: following tag {self.chosen}")
                    self.others[e.robot] += 1
                    self.problems.add("ranges from another tag",
                                      f"left out a range of tag {e.robot} (following tag {self.chosen})")
                    continue
            out.append(e)
        return out


class SilenceWatch:
    """Says so while a stream runs on without a single range."""

    def __init__(self, limit: int, fmt, notice):
        self.limit, self.fmt, self.notice = limit, fmt, notice
        self.bytes = 0
        self.sample = b""
        self.reported = False
        self.ranges = 0

    def saw(self, data: bytes, events: list[Event]) -> None:
        n = sum(isinstance(e, RangeEvent) for e in events)
        self.ranges += n
        if n:
            self.bytes, self.sample, self.reported = 0, b"", False
            return
        self.bytes += len(data)
        if len(self.sample) < 60:
            self.sample += data[: 60 - len(self.sample)]
        if self.bytes > self.limit and not self.reported:
            self.reported = True
            self.notice(f"no range in the last {self.bytes} bytes read as {self.fmt()}; "
                        f"they begin {self.sample!r}")


class StreamDecoder:
    """``every_tag``: keep every tag's ranges when ``config.tag`` names none (a capture read as a
    multi-tag source), rather than the first tag's."""

    def __init__(self, device_format: str, config: LiveConfig, file_anchors: list[KnownAnchor] = (),
                 problems: Problems | None = None, notice=None, every_tag: bool = False):
        self.problems = problems if problems is not None else Problems()
        self.notice = notice or (lambda msg: None)
        uwb = make_parser(device_format, config, self.problems, self.notice)
        self.parsers = {UWB: uwb, ODOM: make_odometry_parser(config, self.problems)}
        self.file_anchors = list(file_anchors)
        self.anchors_at_start: list[KnownAnchor] | None = None
        self.tags = TagFilter(config.tag, self.problems, self.notice, every_tag)
        self.silence = SilenceWatch(config.silent_bytes, self.format_name, self.notice)
        self._late: set[str] = set()

    def format_name(self) -> str:
        p = self.parsers[UWB]
        return getattr(p, "format_name", p.name)

    def decode(self, t: float, port: str, data: bytes) -> list[Event]:
        parser = self.parsers.get(port)
        if parser is None:
            self.problems.add("unknown port", f"data from unknown port {port!r} ignored")
            return []
        events = parser.feed(data, t)
        if port == UWB:
            events = self.tags.keep(events)
            self.silence.saw(data, events)
        return self._noted(parser, events)

    def finish(self) -> list[Event]:
        """The stream ended: what the UWB parser still held (ranges waiting for a tag height)."""
        parser = self.parsers[UWB]
        events = self.tags.keep(parser.finish())
        self.silence.ranges += sum(isinstance(e, RangeEvent) for e in events)  # held ones count too
        return self._noted(parser, events)

    def _noted(self, parser, events: list[Event]) -> list[Event]:
        if self.anchors_at_start is None and any(isinstance(e, RangeEvent) for e in events):
            self.anchors_at_start = self._merged_anchors()
        elif self.anchors_at_start is not None:
            self._note_late_anchors(parser)
        return events

    def reopened(self, port: str) -> None:
        if port in self.parsers:
            self.parsers[port].reset()

    def _merged_anchors(self) -> list[KnownAnchor]:
        # The anchors file wins over the device's configuration: the user typed it for this run.
        merged = {a.id: a for a in self.parsers[UWB].known_anchors.values()}
        merged.update({a.id: a for a in self.file_anchors})
        return [merged[k] for k in sorted(merged)]

    def _note_late_anchors(self, parser) -> None:
        if len(parser.known_anchors) <= len(self.anchors_at_start) + len(self._late):
            return
        have = {a.id for a in self.anchors_at_start}
        for aid in parser.known_anchors:
            if aid not in have and aid not in self._late:
                self._late.add(aid)
                self.problems.add("anchor announced after start",
                                  f"anchor {aid}'s configured position arrived after the estimators "
                                  f"started; it is mapped from ranges instead")
