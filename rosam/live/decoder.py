"""Raw chunks from the ports -> events, the one place live runs and replays share.

The live reader threads and the recording replay both call ``StreamDecoder.decode`` with the
same (t, port, bytes) chunks in the same order, so both give the very same events. Known
anchors for the estimators are fixed when the first event appears (``anchors_at_start``):
the anchors file plus whatever positions the device announced up to then (DWM1001 lines
carry them in the same line as the ranges); later announcements are counted, not used.
"""
from __future__ import annotations

from rosam.core.events import Event, RangeEvent
from rosam.core.source import KnownAnchor, Problems
from rosam.live.config import LiveConfig
from rosam.live.formats import make_odometry_parser, make_parser

UWB, ODOM = "uwb", "odom"


class StreamDecoder:
    def __init__(self, device_format: str, config: LiveConfig, file_anchors: list[KnownAnchor] = (),
                 problems: Problems | None = None):
        self.problems = problems if problems is not None else Problems()
        self.parsers = {UWB: make_parser(device_format, config, self.problems),
                        ODOM: make_odometry_parser(config, self.problems)}
        self.file_anchors = list(file_anchors)
        self.anchors_at_start: list[KnownAnchor] | None = None
        self._late: set[str] = set()

    def decode(self, t: float, port: str, data: bytes) -> list[Event]:
        parser = self.parsers.get(port)
        if parser is None:
            self.problems.add("unknown port", f"data from unknown port {port!r} ignored")
            return []
        events = parser.feed(data, t)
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
