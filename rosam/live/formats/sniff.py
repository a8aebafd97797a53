"""`--format auto`: find the device format in the bytes themselves.

Every known parser reads the first bytes on the side (its own counters, nothing reported);
the one whose records carry ranges, less the bad records it met, wins once it has a few and
leads every other. Binary frames are recognised by their headers, lengths and checksums, text
formats by their line shapes, so one format's lines are another's unknown lines. The bytes
read while deciding are then fed, with their own arrival stamps, to the winner, so nothing is
lost. Until then nothing is emitted; after ``live.sniff_bytes`` with no winner the stream is
reported (with a sample) while it goes on. A stream that stops giving ranges to its format for
that long is sniffed again, and a change of format is reported as it happens.
"""
from __future__ import annotations

from collections import deque

from .base import Parser

MIN_RECORDS = 3  # range records the winner needs before the stream ends


def candidates() -> list[str]:
    from . import FORMATS
    return sorted(FORMATS)


def score(fmt: str, chunks, config) -> tuple[int, int]:
    """(range records - bad records, range records) of ``fmt`` on ``chunks``, quietly. Lines a
    format does not know (banners, prompts, echoed commands) are no evidence against it, nor
    are its notices (a frame without ranges, a range passed unprojected, a near range
    clamped: facts about good records); broken records of its own shape, bad checksums and
    garbage are (``Parser.bad``)."""
    from . import make_parser
    p = make_parser(fmt, config)
    for t, data in chunks:
        p.feed(data, t)
    return p.range_records - p.bad_records, p.range_records


def best_format(chunks, config, final: bool = False) -> str | None:
    scores = sorted(((score(f, chunks, config), f) for f in candidates()), reverse=True)
    (top, n), fmt = scores[0]
    runner_up = scores[1][0][0] if len(scores) > 1 else -1
    if n >= (1 if final else MIN_RECORDS) and top > runner_up and top > 0:
        return fmt
    return None


def sample(chunks, n: int = 60) -> str:
    data = b"".join(d for _, d in chunks)[:n]
    return repr(data)


class AutoParser(Parser):
    name = "auto"

    def __init__(self, config=None, problems=None, notice=None):
        super().__init__(config, problems)
        self.notice = notice or (lambda msg: None)
        self.chosen: Parser | None = None
        self._pending: list[tuple[float, bytes]] = []  # bytes read while no format is chosen
        self._recent: deque[tuple[float, bytes]] = deque()  # the last sniff_bytes, for re-sniffing
        self._recent_bytes = self._silent_since = 0
        self._reported_none = False
        self._new_bytes = 0  # read since the last attempt: attempts are spaced, not per byte

    @property
    def format_name(self) -> str:
        return self.chosen.name if self.chosen else "auto"

    @property
    def binary(self) -> bool:  # unknown until chosen: the recorder then decides per chunk
        return bool(self.chosen and self.chosen.binary)

    @property
    def known_anchors(self):
        return self.chosen.known_anchors if self.chosen else {}

    @known_anchors.setter
    def known_anchors(self, _value):
        pass  # the base class initialiser sets it; the chosen parser owns the real one

    def feed(self, data: bytes, t: float):
        if self.chosen is None:
            return self._undecided(data, t)
        self._remember(data, t)
        before = self.chosen.range_records
        out = self.chosen.feed(data, t)
        self._silent_since = 0 if self.chosen.range_records > before else self._silent_since + len(data)
        if self._silent_since > self.config.sniff_bytes:
            out += self._resniff()
        return out

    def _undecided(self, data: bytes, t: float):
        self._pending.append((t, data))
        self._new_bytes += len(data)
        size = sum(len(d) for _, d in self._pending)
        if self._new_bytes < max(1, min(256, size // 4)):
            return []
        self._new_bytes = 0
        fmt = best_format(self._pending, self.config)
        if fmt is None:
            if size > self.config.sniff_bytes:
                if not self._reported_none:
                    self._reported_none = True
                    self.notice(f"no known device format in the first {size} bytes "
                                f"(tried {', '.join(candidates())}); they begin {sample(self._pending)}")
                while len(self._pending) > 1 and size > 2 * self.config.sniff_bytes:
                    size -= len(self._pending.pop(0)[1])
                    self.problems.add("auto: bytes in no known format", "auto: dropped bytes no parser reads")
            return []
        return self._choose(fmt, self._pending, "found")

    def _choose(self, fmt: str, chunks, how: str):
        from . import make_parser
        old = self.chosen.name if self.chosen else None
        self.chosen = make_parser(fmt, self.config, self.problems)
        self.notice(f"device format {fmt} {how}" + (f" (was {old})" if old else ""))
        if old:
            self.problems.add("auto: format changed", f"auto: the stream changed from {old} to {fmt}")
        self._pending, self._silent_since = [], 0
        out = []
        for t, data in list(chunks):
            out += self.chosen.feed(data, t)
            self._remember(data, t)
        return out

    def _resniff(self):
        self._silent_since = 0
        fmt = best_format(list(self._recent), self.config)
        if fmt is None or fmt == self.chosen.name:
            return []
        recent, self._recent, self._recent_bytes = list(self._recent), deque(), 0
        return self.chosen.finish() + self._choose(fmt, recent, "found")

    def _remember(self, data: bytes, t: float) -> None:
        self._recent.append((t, data))
        self._recent_bytes += len(data)
        while len(self._recent) > 1 and self._recent_bytes > self.config.sniff_bytes:
            self._recent_bytes -= len(self._recent.popleft()[1])

    def finish(self):
        if self.chosen is None and self._pending:
            fmt = best_format(self._pending, self.config, final=True)
            if fmt is None:
                return []
            out = self._choose(fmt, self._pending, "found")
            return out + self.chosen.finish()
        return self.chosen.finish() if self.chosen else []

    def reset(self) -> None:
        if self.chosen is not None:
            self.chosen.reset()
