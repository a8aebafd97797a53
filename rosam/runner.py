"""The one loop: feed one source to any number of estimators, in one pass.

Because every estimator is fed from the same iteration, "both read the same stream" holds by
construction; the runner also hashes what each consumed so a test can prove it. Timing,
progress and the online trajectories exist here once, for every estimator.
"""
from __future__ import annotations

import hashlib
import time
from array import array
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from rosam.core.estimator import Estimate, Estimator
from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.source import Source
from rosam.core.stream import checked_events
from rosam.core.trajectory import Trajectory, TrajectoryRecorder


@dataclass
class RobotRun:
    """One robot's part of a run of several robots (``EstimatorRun.robots``)."""

    online: TrajectoryRecorder = field(default_factory=TrajectoryRecorder)
    _online_cov: array = field(default_factory=lambda: array("d"))
    final: Trajectory | None = None
    refined: Trajectory | None = None
    estimate: Estimate | None = None  # at the end (after refine): this robot's map as its estimator has it
    stats: dict = field(default_factory=dict)

    def online_covariances(self) -> np.ndarray:
        return np.frombuffer(self._online_cov, dtype=float).reshape(-1, 3, 3).copy()


@dataclass
class EstimatorRun:
    """Everything the runner recorded about one estimator.

    With several robots in the stream, ``online``, ``final`` and ``refined`` are the first
    robot's (``lead``) and ``robots`` holds every robot's, the first included; with one robot
    ``robots`` stays empty and nothing else differs from a run of one robot."""

    name: str
    estimator: Estimator
    online: TrajectoryRecorder = field(default_factory=TrajectoryRecorder)
    # 3x3 pose covariance per online pose, flattened (NaN where the estimator gave none).
    _online_cov: array = field(default_factory=lambda: array("d"))
    lead: str | None = None
    robots: dict[str | None, RobotRun] = field(default_factory=dict)
    latencies_s: array = field(default_factory=lambda: array("d"))
    wall_s: float = 0.0
    final: Trajectory | None = None
    final_estimate: Estimate | None = None
    refined: Trajectory | None = None
    refined_estimate: Estimate | None = None
    refine_s: float | None = None
    stream_hash: str = ""
    # Exceptions that escaped the estimator (its process/estimate/finish/refine): counted and
    # the first messages kept, so one failure is reported rather than losing the run.
    internal_errors: int = 0
    error_messages: list[str] = field(default_factory=list)

    def failed(self, where: str, e: BaseException) -> None:
        self.internal_errors += 1
        msg = f"{where}: {type(e).__name__}: {e}"[:300]
        # the first few, and the first of each call (a finish() failure after many process() ones)
        if len(self.error_messages) < 5 or not any(m.startswith(f"{where}: ") for m in self.error_messages):
            self.error_messages.append(msg)

    def last_online_cov(self) -> np.ndarray:
        """The latest online pose's 3x3 covariance (NaN when none was given)."""
        return np.asarray(self._online_cov[-9:], dtype=float).reshape(3, 3)

    def online_covariances(self) -> np.ndarray:
        """(N, 3, 3), one per online pose; all-NaN matrices where no covariance was given."""
        return np.frombuffer(self._online_cov, dtype=float).reshape(-1, 3, 3).copy()


@dataclass
class RunResult:
    source: Source
    runs: dict[str, EstimatorRun]
    ranges: list[RangeEvent]
    first_t: float | None
    last_t: float | None
    n_events: int
    interrupted: bool = False  # Ctrl-C during the pass: the results cover what was read before it

    @property
    def duration_s(self) -> float:
        if self.first_t is None or self.last_t is None:
            return 0.0
        return float(self.last_t - self.first_t)


def _progress(total_hint, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    # disable=None: no bar when stderr is not a terminal (CI logs, pipes).
    return tqdm(total=total_hint, unit="s", unit_scale=False, leave=False, dynamic_ncols=True, disable=None,
                bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s of data [{elapsed}<{remaining}]")


_NO_COV = [float("nan")] * 9
_UNSET = object()  # no event yet, so no first robot (None is a robot: the unnamed one)


def _call(run: EstimatorRun, where: str, fn, *args):
    """``fn(*args)``; an exception is counted on ``run`` and None returned."""
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - one estimator's bug must not lose every result
        run.failed(where, e)
        return None


def _record_online(run: EstimatorRun, t: float, robot: str | None = None) -> None:
    """The online pose after an event of ``robot``: into ``run.online`` for the first robot
    the stream named (the only one, mostly), into ``run.robots`` for any other."""
    of = getattr(run.estimator, "estimate_of", None)
    est = _call(run, "estimate", of, robot) if of is not None else _call(run, "estimate", run.estimator.estimate)
    many = robot != run.lead
    if est is None:
        return
    p = np.asarray(est.pose, dtype=float)
    if not np.all(np.isfinite(p)):
        return  # an estimator never emits NaN; if one tried, the pose is not recorded
    into = run.robots.setdefault(robot, RobotRun()) if many else run
    into.online.append(t, p)
    cov = _NO_COV if est.cov is None else np.asarray(est.cov, dtype=float).reshape(-1)[:9]
    into._online_cov.extend(cov)


def run_estimators(
    source: Source,
    estimators: dict[str, Estimator],
    progress: bool = False,
    refine: bool = False,
    on_event: Callable[[Event, dict[str, EstimatorRun]], None] | None = None,
    keep_ranges: bool = True,
    limits=None,
) -> RunResult:
    """One pass of ``source`` through every estimator; then finish, final and refine.

    Each estimator's ``wall_s`` is the time of its ``process`` calls, of the ``estimate()``
    after each online pose and of ``finish()``; the refine is timed apart (``refine_s``).
    ``latencies_s`` holds one ``process`` call each. Ctrl-C ends the pass early: what was read
    is finished and returned with ``interrupted`` set (no refine then).
    ``keep_ranges=False`` keeps no copy of the ranges (no range residual metrics then), for
    benchmarks that must show an estimator's memory staying flat on very long streams.
    ``limits``: the ``[input]`` settings for the stream guard (``rosam.core.validate``)."""
    runs = {name: EstimatorRun(name, est) for name, est in estimators.items()}
    hashes = {name: hashlib.sha256() for name in runs}
    ranges: list[RangeEvent] = []
    first_t = last_t = None
    n = 0
    seen_odometry: set = set()  # the robots whose odometry has come
    lead = _UNSET
    gt = source.meta.ground_truth
    bar = _progress(float(gt.trajectory.t[-1] - gt.trajectory.t[0]) if gt and len(gt.trajectory) else None,
                    progress and source.meta.finite)
    shown = 0.0
    interrupted = False
    try:
        for ev, key in checked_events(source, source.problems, limits, with_keys=True):
            n += 1
            first_t = ev.t if first_t is None else first_t
            last_t = ev.t
            is_odom = isinstance(ev, OdometryEvent)
            robot = ev.robot
            if lead is _UNSET:
                lead = robot
                for run in runs.values():
                    run.lead = robot
            if is_odom:
                seen_odometry.add(robot)
            if keep_ranges and isinstance(ev, RangeEvent):
                ranges.append(ev)
            key = key.encode()  # events are frozen: every estimator is handed this one
            for name, run in runs.items():
                hashes[name].update(key)
                t0 = time.perf_counter()
                _call(run, "process", run.estimator.process, ev)
                dt = time.perf_counter() - t0
                run.latencies_s.append(dt)
                # Online poses are recorded after each odometry event; a robot without
                # odometry is recorded after each of its ranges instead.
                if is_odom or robot not in seen_odometry:
                    _record_online(run, ev.t, robot)
                run.wall_s += time.perf_counter() - t0
            if on_event is not None:
                on_event(ev, runs)
            if bar is not None and ev.t - first_t - shown >= 1.0:
                bar.update(ev.t - first_t - shown)
                shown = ev.t - first_t
    except KeyboardInterrupt:
        interrupted = True  # keep what was read: finished below, written by the pipeline
    finally:
        if bar is not None:
            bar.close()
    for name, run in runs.items():
        run.stream_hash = hashes[name].hexdigest()
        interrupted = _finish(run, refine and source.meta.finite and not interrupted) or interrupted
    return RunResult(source, runs, ranges, first_t, last_t, n, interrupted)


def _finish(run: EstimatorRun, refine: bool) -> bool:
    """finish, final trajectory, final estimate, refine; True when Ctrl-C cut the refine
    short (the smoother's estimate before it is kept)."""
    est = run.estimator
    t0 = time.perf_counter()
    _call(run, "finish", est.finish)
    run.wall_s += time.perf_counter() - t0
    run.final = _call(run, "final_trajectory", est.final_trajectory)
    run.final_estimate = _call(run, "estimate", est.estimate)
    if run.robots:
        _robot_finals(run)
    cut = False
    if refine and hasattr(est, "refine"):
        t0 = time.perf_counter()
        try:
            run.refined = _call(run, "refine", est.refine)
        except KeyboardInterrupt:
            run.refined = None
            cut = True
        else:
            run.refine_s = time.perf_counter() - t0
            run.refined_estimate = _call(run, "estimate", est.estimate) if run.refined is not None else None
    if run.robots:
        _finish_robots(run)
    return cut


def _robot_finals(run: EstimatorRun) -> None:
    """Each robot's final trajectory, the first robot's included: read before the refine,
    which moves the keyframes the final trajectory is read from."""
    est: Any = run.estimator  # an estimator of several robots (rosam.multirobot.ManyRobots)
    run.robots = {run.lead: RobotRun(run.online, run._online_cov), **run.robots}
    for r in est.robots():
        run.robots.setdefault(r, RobotRun()).final = _call(run, "final_trajectory", est.final_trajectory_of, r)


def _finish_robots(run: EstimatorRun) -> None:
    """Each robot's refined trajectory, estimate and stats."""
    est: Any = run.estimator
    for r in est.robots():
        rr = run.robots.setdefault(r, RobotRun())
        rr.refined = _call(run, "refine", est.refined_of, r) if run.refined is not None else None
        rr.estimate = _call(run, "estimate", est.estimate_of, r)
        stats = _call(run, "stats", est.stats_of, r)
        rr.stats = stats.as_dict() if stats is not None else {}
