"""What a source is: an iterator of events in time order, with metadata beside it.

Ground truth lives in ``SourceMeta.ground_truth`` and is read only by metrics and reports;
estimators are built from an ``EstimatorContext`` that carries no ground truth at all.
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from .events import Event
from .trajectory import Trajectory


@dataclass(frozen=True)
class KnownAnchor:
    """An anchor position known before the run (tape survey, device configuration)."""

    id: str
    x: float
    y: float
    sigma: float  # one-sigma position uncertainty (m); 0 means surveyed exactly


@dataclass
class GroundTruth:
    """Reference trajectory and anchor positions, for evaluation only.

    ``valid_from``: times before it are unreliable (Plaza2's first ~225 GT poses) and are
    left out of the metrics.
    """

    trajectory: Trajectory
    anchors: dict[str, tuple[float, float]] = field(default_factory=dict)
    valid_from: float | None = None
    # Several robots: each robot's own truth by its id (``trajectory`` is then empty or the
    # first robot's); the metrics score each robot on its own and all together.
    robots: dict[str, Trajectory] = field(default_factory=dict)

    def scored(self, times) -> np.ndarray:
        """Which of ``times`` the metrics score: inside the truth's span, from ``valid_from``."""
        g = self.trajectory
        t = np.asarray(times, dtype=float)
        if len(g) == 0:
            return np.zeros(len(t), dtype=bool)
        t0 = g.t[0] if self.valid_from is None else max(g.t[0], self.valid_from)
        return (t >= t0) & (t <= g.t[-1])


@dataclass
class SourceMeta:
    name: str
    finite: bool = True
    start_pose: tuple[float, float, float] | None = None
    known_anchors: list[KnownAnchor] = field(default_factory=list)
    ground_truth: GroundTruth | None = None
    description: str = ""
    extra: dict = field(default_factory=dict)
    # Several robots (events name them): their ids when the source knows them before the
    # stream, and each one's start pose when given (``start_pose`` is the one robot's).
    robots: list[str] = field(default_factory=list)
    start_poses: dict[str, tuple[float, float, float]] = field(default_factory=dict)


class Problems:
    """Counts of bad input met while reading, with the first few messages kept verbatim.

    Bad input never raises: it is counted here and reported at the end of a run.
    ``fatal`` marks problems that should make the command exit non-zero (a malformed line
    in a log file), though everything read before and after it is still used.
    """

    MAX_MESSAGES = 20

    def __init__(self):
        self.counts: Counter[str] = Counter()
        self.messages: list[str] = []
        self.fatal = False

    def add(self, kind: str, message: str, fatal: bool = False) -> None:
        self.counts[kind] += 1
        self.fatal = self.fatal or fatal
        if len(self.messages) < self.MAX_MESSAGES:
            self.messages.append(message)

    def clear(self) -> None:
        """Forget what was counted: a source re-read from its start counts afresh. Cleared in
        place, since the runner's stream guard holds this very object."""
        self.counts.clear()
        self.messages.clear()
        self.fatal = False

    def __bool__(self) -> bool:
        return bool(self.counts)

    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        return ", ".join(f"{n} {k}" for k, n in sorted(self.counts.items()))

    def as_dict(self) -> dict:
        return dict(sorted(self.counts.items()))


class Source:
    """An iterable of events plus metadata. Iterating twice replays the same events for
    finite sources (a file is re-read, a simulator re-seeded); a live source iterates once."""

    def __init__(self, meta: SourceMeta, events: Iterable[Event] | None = None):
        self.meta = meta
        self.problems = Problems()
        self._iterable = events

    def __iter__(self) -> Iterator[Event]:
        if self._iterable is None:
            raise NotImplementedError
        return iter(self._iterable)


@dataclass(frozen=True)
class EstimatorContext:
    """What an estimator may know besides the event stream. No ground truth, by design."""

    start_pose: tuple[float, float, float] | None = None
    known_anchors: tuple[KnownAnchor, ...] = ()
    finite: bool = True
    # Several robots: each one's start pose by id (``start_pose`` is then the first robot's).
    start_poses: tuple[tuple[str, tuple[float, float, float]], ...] = ()

    @classmethod
    def from_meta(cls, meta: SourceMeta, use_known_anchors: bool = True) -> "EstimatorContext":
        return cls(
            start_pose=meta.start_pose,
            known_anchors=tuple(meta.known_anchors) if use_known_anchors else (),
            finite=meta.finite,
            start_poses=tuple(meta.start_poses.items()),
        )

    def for_robot(self, robot: str | None) -> "EstimatorContext":
        """The context of one robot of several: its own start pose (none when not given)."""
        poses = dict(self.start_poses)
        if robot is None or not poses:
            return self
        return dataclasses.replace(self, start_pose=poses.get(robot), start_poses=())


def as_float_array(rows) -> np.ndarray:
    return np.asarray(rows, dtype=float)
