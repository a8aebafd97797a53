"""Several robots' tracks in one window: each robot keeps its own ``Track`` (keyframes, the
odometry since, ranges waiting for the odometry that brackets them), and their keyframes are
numbered in one sequence, so the window, start-up, anchors and refine see one set of poses
x0, x1, ... whatever robot each belongs to.

A robot's ``Track`` stores its keyframes through views onto the shared arrays (``RobotTimes``,
``RobotPoses``): what the window writes into the shared poses is what the robot's track reads,
with no copy to keep in step. Records leave a robot's track with its own keyframe numbers and
are renumbered here. A robot's first keyframe is a ``BetweenRecord`` with ``i == j`` (a prior
on its start: rel the pose, cov its covariance), so each keyframe still has one record.
"""
from __future__ import annotations

from array import array

import numpy as np

from .graph import BetweenRecord, RangeRecord
from .motion import compose
from .rows import Rows
from .track import Track, sensor_positions


class RobotTimes:
    """A robot's keyframe times: its entries of the shared ``array('d')``; appending one
    numbers the keyframe and records whose it is."""

    __slots__ = ("_all", "_idx", "_owner", "_r")

    def __init__(self, shared: array, idx: array, owner: array, r: int):
        self._all, self._idx, self._owner, self._r = shared, idx, owner, r

    def append(self, t: float) -> None:
        self._idx.append(len(self._all))
        self._owner.append(self._r)
        self._all.append(t)

    def __len__(self) -> int:
        return len(self._idx)

    def __getitem__(self, i: int) -> float:
        return self._all[self._idx[i]]

    def __array__(self, dtype=None, copy=None):
        a = np.frombuffer(self._all, dtype=float)[np.frombuffer(self._idx, dtype=np.int64)] if self._idx else np.zeros(0)
        return a if dtype is None else a.astype(dtype)


class RobotPoses:
    """A robot's keyframe poses: its rows of the shared ``Rows``. Its length counts the poses
    appended, which trail the times by one inside ``Track.new_keyframe`` (time first)."""

    __slots__ = ("_all", "_idx", "_n")

    def __init__(self, shared: Rows, idx: array):
        self._all, self._idx, self._n = shared, idx, 0

    def append(self, row) -> None:
        self._all.append(row)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def _at(self, i: int) -> int:
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(i)
        return self._idx[i]

    def __getitem__(self, i):
        if isinstance(i, (int, np.integer)):
            return self._all[self._at(int(i))]
        return self.array()[i]

    def __setitem__(self, i: int, row) -> None:
        self._all[self._at(i)] = row

    def array(self) -> np.ndarray:
        """The robot's rows (a copy: the shared rows are interleaved)."""
        if not self._n:
            return np.zeros((0, 3))
        return self._all.array()[np.frombuffer(self._idx, dtype=np.int64)[: self._n]]


class MultiTrack:
    """The robots' tracks, their keyframes in one numbering. What the window, start-up and
    refine ask of a track (``kf_t``, ``kf_pose``, ``len``, sensor positions) is answered over
    every robot's keyframes; what belongs to one track (the start prior, the distance driven,
    range-only mode) is the first robot's, which fixes the frame."""

    def __init__(self, make_track):
        self._make = make_track  # robot -> Track with the robot's start and noise
        self.kf_t = array("d")
        self.kf_pose = Rows(3)
        self.robot_of_kf = array("q")  # keyframe -> index of its robot in ``order``
        self.tracks: dict = {}
        self.order: list = []
        self._idx: dict = {}
        self.current = None  # the robot whose event is being taken: its kf_cov is the one asked
        self.on_first_keyframe = lambda t: None

    # ------------------------------------------------------------------ robots
    def add_robot(self, robot, start, start_cov) -> Track:
        tr = self._make(robot, start, start_cov)
        idx = array("q")
        tr.kf_t = RobotTimes(self.kf_t, idx, self.robot_of_kf, len(self.order))
        tr.kf_pose = RobotPoses(self.kf_pose, idx)
        self._idx[robot] = idx
        self.tracks[robot] = tr
        self.order.append(robot)
        tr.on_first_keyframe = self._first_keyframe
        return tr

    def _first_keyframe(self, t: float) -> None:
        if len(self.kf_t) == 1:  # the frame's first pose, x0, whichever robot made it
            self.on_first_keyframe(t)

    @property
    def lead_robot(self):
        """The robot of x0, the gauge (before any keyframe: the first robot added)."""
        return self.order[self.robot_of_kf[0]] if len(self.robot_of_kf) else self.order[0]

    @property
    def lead(self) -> Track:
        return self.tracks[self.lead_robot]

    def robot_at(self, k: int):
        return self.order[self.robot_of_kf[k]]

    def newest_of(self, robot) -> int | None:
        idx = self._idx.get(robot)
        return idx[-1] if idx else None

    # ------------------------------------------------------------------ intake
    def take(self, robot, ev):
        """The records of ``robot``'s event, in the shared numbering."""
        for rec in self.tracks[robot].take(ev):
            yield self._renumber(robot, rec)

    interleaved = True  # a robot's held ranges get keyframes at their own, older times

    def other_newest(self) -> list[int]:
        """Each robot's newest keyframe but the newest of all (the window reads them back and
        takes their marginals too: the newest of all is one robot's only)."""
        n = len(self.kf_pose)
        return [idx[-1] for idx in self._idx.values() if idx and idx[-1] != n - 1]

    def set_kf_cov(self, k: int, cov) -> None:
        """Keyframe k's marginal, from the window: its robot's latest keyframe covariance
        when k is that robot's newest."""
        robot = self.robot_at(k)
        if self.newest_of(robot) == k:
            self.tracks[robot].kf_cov = cov

    def _renumber(self, robot, rec):
        idx = self._idx[robot]
        if isinstance(rec, RangeRecord):
            rec.k = idx[rec.k]
            return rec
        rec.i, rec.j = idx[rec.i], idx[rec.j]
        if rec.cv is not None:
            rec.cv = (idx[rec.cv[0]], *rec.cv[1:])
        return rec

    def start_record(self, robot) -> BetweenRecord | None:
        """The prior on a robot's first keyframe, once it has one (not the first robot's: the
        start-up's gauge prior on x0 is that)."""
        idx = self._idx[robot]
        if not idx or idx[0] == 0:
            return None
        tr = self.tracks[robot]
        return BetweenRecord(idx[0], idx[0], np.asarray(tr.start, dtype=float).copy(), np.asarray(tr.start_cov).copy())

    def finish(self, robot, t_last: float):
        for rec in self.tracks[robot].finish(t_last):
            yield self._renumber(robot, rec)

    # ------------------------------------------------------------------ the window's view
    def __len__(self) -> int:
        return len(self.kf_pose)

    def sensor_xy(self, k: int, offset) -> np.ndarray:
        return compose(self.kf_pose[k], (offset[0], offset[1], 0.0))[:2]

    def sensor_positions(self, recs) -> np.ndarray:
        return sensor_positions(self.kf_pose.array(), recs)

    def __getattr__(self, name):
        # the first robot's: start, start_cov, distance, range_only, inc, velocity, ...
        if name.startswith("_") or "tracks" not in self.__dict__ or not self.__dict__["order"]:
            raise AttributeError(name)
        return getattr(self.lead, name)

    def __setattr__(self, name, value):
        if name in ("start", "start_cov") and "order" in self.__dict__ and self.order:
            setattr(self.lead, name, value)
        elif name == "kf_cov" and "order" in self.__dict__ and self.order:
            # the window's marginal of the newest keyframe: its robot's
            n = len(self.kf_pose)
            tr = self.tracks[self.robot_at(n - 1)] if n else self.lead
            tr.kf_cov = value
        else:
            object.__setattr__(self, name, value)

    @property
    def kf_cov(self):
        if self.current is not None and self.current in self.tracks:
            return self.tracks[self.current].kf_cov
        n = len(self.kf_pose)
        return (self.tracks[self.robot_at(n - 1)] if n else self.lead).kf_cov
