"""Raw chunks from the ports -> events, the one place live runs, replays and captures share.

The live reader threads, the recording replay and the capture reader all call
``StreamDecoder.decode`` with (t, port, bytes) chunks, so the same bytes give the same events.
Known anchors for the estimators are fixed when the first range appears (``anchors_at_start``):
the anchors file plus whatever positions the device announced up to then (DWM1001 lines carry
them in the same line as the ranges); later announcements are counted, not used.

Two things no estimator should have to know are settled here. Tags: a stream can carry several
tags' ranges; every tag is kept, each range naming its tag, unless ``live.tag`` / ``live.tags``
pick some, and unnamed odometry is given to one tag (rosam.live.tags). Silence: a UWB stream
that gives no range for ``live.silent_bytes`` is reported while it happens, with the format
tried and a sample of what arrived (no silent zeros).
"""
from __future__ import annotations

from rosam.core.events import Event, RangeEvent
from rosam.core.source import KnownAnchor, Problems
from rosam.live.config import LiveConfig
from rosam.live.formats import make_odometry_parser, make_parser
from rosam.live.tags import TagFilter

UWB, ODOM = "uwb", "odom"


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
    """``announce_tags``: say on ``notice`` when a tag appears, goes silent or is back (a live
    run; a capture lists its tags once it is read)."""

    def __init__(self, device_format: str, config: LiveConfig, file_anchors: list[KnownAnchor] = (),
                 problems: Problems | None = None, notice=None, announce_tags: bool = False):
        self.problems = problems if problems is not None else Problems()
        self.notice = notice or (lambda msg: None)
        uwb = make_parser(device_format, config, self.problems, self.notice)
        self.parsers = {UWB: uwb, ODOM: make_odometry_parser(config, self.problems)}
        self.file_anchors = list(file_anchors)
        self.anchors_at_start: list[KnownAnchor] | None = None
        self.tags = TagFilter(config, self.problems, self.notice, announce_tags)
        self.parsed = 0  # events the parser gave for the last chunk, before any was left out or held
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
        self.parsed = len(events)
        if port == UWB:
            events = self.tags.keep(events, t)
            self.silence.saw(data, events)
        else:
            events = self.tags.own(events)
        return self._noted(parser, events)

    def finish(self) -> list[Event]:
        """The stream ended: what the UWB parser still held (ranges waiting for a tag height)."""
        parser = self.parsers[UWB]
        events = self.tags.keep(parser.finish())
        self.silence.ranges += sum(isinstance(e, RangeEvent) for e in events)  # held ones count too
        return self._noted(parser, events + self.tags.finish())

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
