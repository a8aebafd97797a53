"""The estimators of a live run or a replay, fed batch by batch: after each batch, one pose per
estimator for each tag the batch named (one per batch in a stream that names no tag), as a JSON
line on ``out`` (flushed), to the viewer and, the first tag's, to the bag.

Several tags: each estimator is ``make_estimator``'s, so one copy per tag (rosam.multirobot.PerRobot,
a tag added when its first range comes), or the joint form when the tags were named up front
(``live.tags``). Every copy of an estimator runs on that estimator's thread, in event order.

``EstimatorBank`` feeds them in turn on the caller's thread (replays, tests). ``LaneBank``,
the live loop's, gives each estimator a thread of its own fed by a bounded inbox, so one
estimator's slow call (the smoother's start-up batch or a refit: seconds with 16 anchors)
holds up neither the line reader nor the other estimator. Each estimator still sees every
event in order and prints its poses in order; only the interleaving of different
estimators' lines follows their speed.

Threads and the GIL: gtsam's C++ calls do not release it, but the smoother spends them in
Python factors and Python code, where the interpreter hands the GIL over every switch
interval: with the 16-anchor start-up batch (3.9 s in one call) running, another thread was
never kept waiting more than 46 ms (p99 14 ms, one run at load 4). Threads are enough.
"""
from __future__ import annotations

import json
import threading
from collections import deque
from pathlib import Path

import numpy as np

from rosam.core.events import OdometryEvent
from rosam.core.source import EstimatorContext, KnownAnchor, Problems
from rosam.core.stream import checked_events
from rosam.core.tum import write_tum
from rosam.estimators import make_estimator
from rosam.live.clock import now
from rosam.results import robot_file_id

# Batches an estimator may be behind before the inbox stops growing: past it, a new batch's
# events join the newest waiting one (every event is still estimated, in order; the poses of
# the batches joined are not printed). 2000 batches are a minute and more at a device's rate.
INBOX_BATCHES = 2000


class LatencyRing:
    """The newest ``size`` latencies (s) in one array allocated up front: its memory is the
    same from the first pose on. (A deque of Python floats cost 32 bytes a sample and grew
    until it was full, 100,000 samples a quarter of an hour into a live run, 6 MB for two
    estimators: most of the soak's RSS rise.)"""

    def __init__(self, size: int):
        self._a = np.empty(max(int(size), 1))
        self._a.fill(0.0)  # written now: numpy's zeros are pages the kernel maps as they are first written
        self._n = 0  # samples appended in all

    def append(self, x: float) -> None:
        self._a[self._n % len(self._a)] = x
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._a))

    def values(self) -> np.ndarray:
        return self._a[: len(self)]


def pose_record(name: str, est, robot: str | None = None) -> dict | None:
    """One pose line: ``robot`` is the tag (robot) id the pose is of, None in a stream that names none."""
    if est is None:
        return None
    p = np.asarray(est.pose, dtype=float)
    if not np.all(np.isfinite(p)):
        return None  # an estimator never emits NaN; if one tried, nothing is printed
    cov = None
    if est.cov is not None:
        c = np.asarray(est.cov, dtype=float)
        cov = c.tolist() if np.all(np.isfinite(c)) else None
    return {"estimator": name, "robot": robot, "t": float(est.t), "x": float(p[0]), "y": float(p[1]),
            "theta": float(p[2]), "cov": cov}


class EstimatorBank:
    """The estimators of one run, fed batch by batch on the caller's thread."""

    def __init__(self, names: list[str], config, problems: Problems, out=None, viewer=None, start_pose=None,
                 bag=None):
        self.names, self.config, self.problems = names, config, problems
        self.bag = bag  # rosam.bagout.writer.BagOut for --bag-out, or None
        self._t_last = 0.0
        self.saw_odometry = False  # the summary says whose the odometry was
        self.start_pose = start_pose
        self.out, self.viewer = out, viewer
        self.estimators: dict | None = None
        # the summary's latency percentiles: over the newest poses only, so a long run's memory stays flat
        keep = getattr(getattr(config, "live", None), "latency_samples", 100_000)
        self.latencies: dict[str, LatencyRing] = {n: LatencyRing(keep) for n in names}
        self.n_poses: dict[str, int] = {n: 0 for n in names}
        self.poses: list[dict] = []
        self.keep_poses = out is None
        self.failures: list[str] = []  # what could not be written (a TUM, the recording)
        # stdout, the pose list, the viewer and the bag are shared by every estimator's thread
        self._lock = threading.Lock()

    def start(self, anchors: list[KnownAnchor], lead: str | None = None, robots: list[str] | None = None) -> None:
        """``lead``: the tag the start pose is of (later tags start where their ranges put them);
        ``robots``: the tags named up front, for the estimators' joint form."""
        poses = ((lead, self.start_pose),) if lead is not None and self.start_pose is not None else ()
        ctx = EstimatorContext(start_pose=self.start_pose, known_anchors=tuple(anchors), finite=False,
                               start_poses=poses)
        self.estimators = {n: make_estimator(n, self.config, ctx, robots or None) for n in self.names}
        if self.viewer is not None:
            self.viewer.anchors(anchors)

    def feed(self, batch) -> None:
        events = self._checked(batch)
        for k, name in enumerate(self.estimators or {}):
            self._step(k, name, events, batch.t)

    def _checked(self, batch) -> list:
        """The batch through the stream guard, to the viewer's ranges and the bag's input."""
        events = list(checked_events(batch.events, self.problems, getattr(self.config, "input", None)))
        with self._lock:
            if self.viewer is not None:
                self.viewer.ranges(batch.t, events)
            for ev in events:
                self._t_last = max(self._t_last, float(ev.t))
                self.saw_odometry = self.saw_odometry or isinstance(ev, OdometryEvent)
                self._to_bag("input", ev)
        return events

    def _step(self, k: int, name: str, events: list, t_arrival: float, show: bool = True) -> None:
        """One estimator takes a batch's events; with ``show``, its pose goes out."""
        assert self.estimators is not None
        est = self.estimators[name]
        for ev in events:
            est.process(ev)
        if not show:
            return
        lead = _lead(est)
        for robot in _named(events) or [lead]:
            self._show(k, name, est, robot, robot == lead, t_arrival)

    def _show(self, k: int, name: str, est, robot, lead: bool, t_arrival: float) -> None:
        """``robot``'s pose after a batch: its JSON line, the viewer, the bag (the lead's only)."""
        of = getattr(est, "estimate_of", None)
        # before its first event an estimator of several robots has none: its own estimate() speaks
        estimate = of(robot) if of is not None and est.robots() else est.estimate()
        rec = pose_record(name, estimate, robot)
        if rec is None:
            return
        stats_of = getattr(est, "stats_of", None)
        with self._lock:
            if self.out is not None:
                self.out.write(json.dumps(rec) + "\n")
                self.out.flush()
                self.latencies[name].append(now() - t_arrival)
                self.n_poses[name] += 1
            if self.keep_poses:
                self.poses.append(rec)
            if self.viewer is not None:
                self.viewer.pose(name, estimate, est.stats if stats_of is None else stats_of(robot), robot)
            if lead:  # the bag's pose topic is one robot's, as a batch run's bag is its first robot's
                self._to_bag("pose", name, k == 0, rec["t"], (rec["x"], rec["y"], rec["theta"]), rec["cov"])

    def _to_bag(self, what: str, *args) -> None:
        """A write to the --bag-out bag; one that fails (a full disk) drops the bag, never the run."""
        if self.bag is None:
            return
        try:
            getattr(self.bag, what)(*args)
        except Exception as e:  # noqa: BLE001 - the estimates and TUM files go on without the bag
            self._drop_bag(e)

    def _drop_bag(self, e: BaseException) -> None:
        self.failures.append(f"bag {self.bag.target} ({getattr(e, 'strerror', None) or e})")
        self.bag.abort()
        self.bag = None

    def settle(self, budget_s: float, log) -> None:
        """Nothing is in flight on the caller's thread."""

    def finish(self, tum_base: Path | None, log) -> dict[str, Path]:
        written = {}
        ends = {}
        for name, est in (self.estimators or {}).items():
            try:
                est.finish()
                traj = est.final_trajectory()
                final = est.estimate()
            except Exception as e:  # noqa: BLE001 - one estimator's failure must not lose the others'
                log(f"{name}: could not finish: {e}")
                continue
            ends[name] = ({"": traj}, final.anchors if final is not None else None)
            if tum_base is None:
                continue
            # RUN.NAME.tum is the first tag's (the only one's); with several tags each has its own
            # too, named as a batch run names them (trajectory_NAME_robot_ID.tum)
            robots = est.robots() if hasattr(est, "robots") else []
            trajs = [(name, traj)] + ([(f"{name}_robot_{robot_file_id(r)}", est.final_trajectory_of(r))
                                      for r in robots] if len(robots) > 1 else [])
            for key, tr in trajs:
                path = write_tum_somewhere(tum_base.parent / f"{tum_base.name}.{key}.tum", tr, log)
                if path is None:
                    self.failures.append(key)
                else:
                    written[key] = path
        if self.bag is not None:
            try:
                written["bag"] = self.bag.close_with(self._t_last, ends)
            except Exception as e:  # noqa: BLE001 - said in the summary, the TUM files are written
                log(f"cannot write the bag: {e}")
                self._drop_bag(e)
        return written


class Inbox:
    """A bounded queue of (events, arrival stamp) that never makes its writer wait: full, the
    newest waiting item takes the new events too (keeping the older stamp, so a latency is
    counted from the first line waiting). Its reader says when it is done with an item, so
    that anyone can wait for it to be idle."""

    def __init__(self, limit: int = INBOX_BATCHES):
        self.limit = max(1, int(limit))
        self._items: deque = deque()
        self._cv = threading.Condition()
        self._working = False  # the reader holds an item it has not finished
        self._closed = False
        self.joined = 0  # batches whose events joined another's (their poses not printed)

    def put(self, events: list, t: float) -> None:
        with self._cv:
            if len(self._items) >= self.limit:
                old, t0 = self._items[-1]
                self._items[-1] = (old + events, t0)
                self.joined += 1
            else:
                self._items.append((events, t))
            self._cv.notify_all()

    def get(self):
        """The oldest item (its reader then calls ``done``); None once closed and empty."""
        with self._cv:
            while not self._items and not self._closed:
                self._cv.wait()
            if not self._items:
                return None
            self._working = True
            return self._items.popleft()

    def done(self) -> None:
        with self._cv:
            self._working = False
            self._cv.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until nothing waits and nothing is being worked on; False on the timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._items and not self._working, timeout)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def drop(self) -> int:
        """Forget what waits (a stop's budget is spent); how many items."""
        with self._cv:
            n = len(self._items)
            self._items.clear()
            self._cv.notify_all()
            return n

    def __len__(self) -> int:
        with self._cv:
            return len(self._items)


class LaneBank(EstimatorBank):
    """Each estimator on its own thread, fed through its own ``Inbox`` (see the module doc)."""

    def __init__(self, *args, inbox_batches: int = INBOX_BATCHES, **kwargs):
        super().__init__(*args, **kwargs)
        self.inbox_batches = inbox_batches
        self.inboxes: dict[str, Inbox] = {}
        self.threads: dict[str, threading.Thread] = {}
        self.errors: dict[str, str] = {}

    def start(self, anchors: list[KnownAnchor], lead: str | None = None, robots: list[str] | None = None) -> None:
        super().start(anchors, lead, robots)
        for k, name in enumerate(self.estimators or {}):
            self.inboxes[name] = Inbox(self.inbox_batches)
            th = threading.Thread(target=self._lane, args=(k, name), name=f"rosam-live-{name}", daemon=True)
            self.threads[name] = th
            th.start()

    def feed(self, batch) -> None:
        events = self._checked(batch)
        for name, box in self.inboxes.items():
            if name not in self.errors:
                box.put(events, batch.t)

    def _lane(self, k: int, name: str) -> None:
        box = self.inboxes[name]
        while (item := box.get()) is not None:
            try:
                self._step(k, name, *item)
            except Exception as e:  # noqa: BLE001 - the other estimators and the outputs go on
                self.errors[name] = f"{type(e).__name__}: {e}"
                box.close()
                box.drop()
            finally:
                box.done()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Every lane has done what it was given (tests wait on this, never on a clock)."""
        return all(box.wait_idle(timeout) for box in self.inboxes.values())

    def settle(self, budget_s: float, log) -> None:
        """After the last feed: each lane finishes its inbox within ``budget_s`` (what is
        left is dropped and said), then its thread ends; a call under way is waited for."""
        end = now() + budget_s
        for box in self.inboxes.values():
            box.close()
        for name, th in self.threads.items():
            th.join(max(0.0, end - now()))
            left = self.inboxes[name].drop()
            th.join()
            if left:
                log(f"{name}: stopped with {left} received batch(es) not estimated (they are in the recording)")
            joined = self.inboxes[name].joined
            if joined:
                log(f"{name}: fell behind; the poses of {joined} batch(es) were not printed (their events were estimated)")
        for name, why in self.errors.items():
            log(f"{name}: failed and stopped: {why}")
            self.failures.append(f"{name} ({why})")


def _lead(est):
    """The estimator's first robot (the only one's; None in a stream that names none)."""
    robots = est.robots() if hasattr(est, "robots") else []
    return robots[0] if robots else None


def _named(events) -> list:
    """The tags a batch's events name, in order (a tag-to-tag range names both)."""
    out: dict = {}
    for ev in events:
        if ev.robot is not None:
            out.setdefault(ev.robot)
        other = getattr(ev, "other", None)
        if other is not None:
            out.setdefault(other)
    return list(out)


def write_tum_somewhere(path: Path, traj, log) -> Path | None:
    """``path``, or, when its disk cannot take it (the recording filled it), the same name in
    the temp folder: the trajectories are written whatever the recording's disk did."""
    import tempfile

    for where in (path, Path(tempfile.gettempdir()) / path.name):
        try:
            write_tum(where, traj)
            return where
        except OSError as e:
            log(f"cannot write {where}: {e.strerror or e}")
    return None
