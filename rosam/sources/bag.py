"""ROS 1 `.bag` and ROS 2 bags (sqlite3 or MCAP), read without ROS by the rosbags package.

    bag:PATH[?ranges=/uwb/*/distance&odom=/wheel_odom&gt=/vicon/robot&odom_from=auto&robots=A,B]

``ranges`` (alias ``range_topic``) is one topic or a pattern over many, one per node pair, with
the ids in the name (``rosam.sources.bag_topics``); ``odom`` (alias ``odom_topic``) the odometry
topic; ``gt`` a ground-truth topic (PoseStamped, PoseWithCovarianceStamped, Odometry or
TransformStamped, e.g. mocap), read once when the bag is opened, for the metrics only. Several
robots: ``odom`` and ``gt`` may be patterns too (``/{robot}/odom``, ``/vicon/*``: ``*`` is the
robot), each robot's odometry and truth its own, and a range topic whose pair names two robots
(a robot of the odometry pattern, of the range pattern's ``{robot}`` or of ``robots=``) is a range
between robots (bag_topics says how). The
messages are streamed: a reorder buffer of ``input.max_time_jump_s`` of bag time puts them in
header-stamp order, so a bag never has to fit in memory.

Ranges come from ``sensor_msgs/Range`` (anchor id = ``header.frame_id``, a leading ``anchor_``
dropped, as the seed names its frames ``anchor_i``) or from any message with ``range`` and
``anchor_id`` fields (the seed's driver message: header, float64 range, uint8 anchor_id).
Odometry comes from ``nav_msgs/Odometry``: consecutive poses become body-frame SE(2) increments
(dx, dy, dtheta in the earlier pose's frame, so a vehicle that slips or crabs keeps its sideways
motion); a publisher that fills only the twist (both poses unset: zero position and identity or
zero orientation) has its body velocities (linear x, y, angular z; the mean of two consecutive
messages) integrated over the interval by the midpoint rule. ``?odom_from=pose|twist`` forces
one. The twist covariance's (vx, vy, wz) block, when stated (not all zero, no negative
variance), becomes the increment's covariance R C R^T dt^2 either way. Stamps are the messages' header stamps (the time the sensor read the value, seed
failure case 5), falling back to the bag's receive time when a header stamp is zero. Topics
are found by type when not named.
"""
from __future__ import annotations

import heapq
import math
from contextlib import contextmanager
from itertools import chain, count
from pathlib import Path
from typing import Sequence

import numpy as np

from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.se2 import between, velocity_increment
from rosam.core.source import GroundTruth, Source, SourceMeta
from rosam.core.trajectory import Trajectory
from rosam.sources.bag_topics import GT_TYPES, TopicPattern, robot_pattern, truth_pose

RANGE_TYPES = ("sensor_msgs/msg/Range", "sensor_msgs/Range")
ODOM_TYPES = ("nav_msgs/msg/Odometry", "nav_msgs/Odometry")
ODOM_FROM = ("auto", "pose", "twist")
_TWIST_AXES = [0, 1, 5]  # vx, vy, wz in ROS's 6x6 (x, y, z, rot x, rot y, rot z) covariance


def one_line(e: BaseException, n: int = 300) -> str:
    """rosbags' messages can quote a whole message definition, newlines and all: one line, cut."""
    text = " ".join(str(e).split())
    return text if len(text) <= n else text[:n] + "..."


def _stamp(msg, bag_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is not None:
        s = header.stamp
        t = float(getattr(s, "sec", 0)) + 1e-9 * float(getattr(s, "nanosec", 0))
        if t > 0.0:
            return t
    return bag_ns * 1e-9


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _pose_set(p) -> bool:
    q = p.orientation
    unset = p.position.x == 0.0 and p.position.y == 0.0 and q.x == 0.0 and q.y == 0.0 and q.z == 0.0
    return not unset


def _twist(msg):
    tw = msg.twist.twist
    c = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)[np.ix_(_TWIST_AXES, _TWIST_AXES)]
    stated = np.any(c != 0.0) and np.all(np.isfinite(c)) and np.all(np.diag(c) >= 0.0)
    return (float(tw.linear.x), float(tw.linear.y), float(tw.angular.z)), (c if stated else None)


class _OdometryIntegrator:
    """nav_msgs/Odometry messages -> OdometryEvents, one per message after the first."""

    def __init__(self, mode: str, robot: str | None = None):
        self.mode, self.robot = mode, robot
        self._last: tuple | None = None  # (t, pose, pose set, twist)

    def __call__(self, msg, t: float) -> OdometryEvent | None:
        p = msg.pose.pose
        pose = (float(p.position.x), float(p.position.y), _yaw(p.orientation))
        cur = (t, pose, _pose_set(p), _twist(msg))
        last, self._last = self._last, cur
        if last is None:
            return None
        dt = t - last[0]
        (vx, vy, w), cov = cur[3]
        use_twist = self.mode == "twist" or (self.mode == "auto" and not (cur[2] or last[2]) and dt > 0.0)
        # (auto, both poses unset and no time between them: the equal poses say "no motion",
        # which is what a driver's first two messages at one stamp mean; there is no interval
        # whose velocities could say anything else)
        if use_twist:
            if not dt > 0.0:
                return None
            (px, py, pw), _ = last[3]
            inc, cov = velocity_increment(0.5 * (vx + px), 0.5 * (vy + py), 0.5 * (w + pw), dt, cov)
            return OdometryEvent(t, float(inc[0]), float(inc[1]), float(inc[2]), cov, self.robot)
        dx, dy, dth = (float(v) for v in between(last[1], pose))
        cov = velocity_increment(vx, vy, w, dt, cov)[1] if (cov is not None and dt > 0.0) else None
        return OdometryEvent(t, dx, dy, dth, cov, self.robot)


LAG_WARMUP = 64  # messages whose median stamp-to-bag-time lag is the reference for the rest


def _anchor_id(msg) -> str:
    if hasattr(msg, "anchor_id"):
        return str(msg.anchor_id)
    frame = str(msg.header.frame_id)
    return frame[len("anchor_"):] if frame.startswith("anchor_") else frame


def _is_range_type(conn) -> bool:
    if conn.msgtype in RANGE_TYPES:
        return True
    # A custom driver message: recognised by its fields in the bag's own definition.
    text = str(getattr(conn.msgdef, "data", conn.msgdef))
    return "anchor_id" in text and "range" in text


class BagSource(Source):
    def __init__(self, path: Path, range_topic: str | None, odom_topic: str | None, odom_from: str = "auto",
                 max_skew_s: float = 10.0, gt_topic: str | None = None, robots: Sequence[str] = ()):
        self.path = path
        self._max_skew_s = max_skew_s
        self._odom_from = odom_from
        with self._reader() as reader:
            topics = {c.topic: c for c in reader.connections}
            listing = ", ".join(sorted(topics)) or "none"
            self._range_ids = self._range_topics(topics, range_topic, listing)
            self._odom_ids = self._odom_topics(topics, odom_topic, gt_topic, listing)
            truth = self._truth(reader, topics, gt_topic, listing) if gt_topic else None
        # Robots: listed, of the odometry pattern, or measuring the ranges; a range topic whose
        # anchor end is one of them is a range between two robots.
        ids = list(robots) + [r for r in self._odom_ids.values() if r] + [r for _, r in self._range_ids.values() if r]
        self.robots = list(dict.fromkeys(ids))
        if len(self.robots) > 1 and any(r is None for _, r in self._range_ids.values()):
            raise SourceError(f"{path}: several robots ({', '.join(self.robots)}) but a range topic that names none; "
                              "name it in the pattern, e.g. ?ranges=/uwb/{robot}/{anchor}/range")
        names = sorted(self._range_ids)
        shown = names[0] if len(names) == 1 else f"{len(names)} topics ({range_topic})"
        odom = sorted(self._odom_ids)
        shown_odom = (odom[0] if len(odom) == 1 else f"{len(odom)} topics ({odom_topic})") if odom else "none"
        super().__init__(SourceMeta(
            name=f"bag:{path.name}", finite=True, ground_truth=truth,
            description=f"ROS bag {path.name}: ranges {shown}, odometry {shown_odom}"
                        + (f", truth {gt_topic}" if gt_topic else "")
                        + (f", robots {', '.join(self.robots)}" if len(self.robots) > 1 else ""),
            robots=self.robots if len(self.robots) > 1 else [],
        ))

    def _odom_topics(self, topics: dict, pattern: str | None, gt_topic: str | None, listing: str) -> dict:
        """topic -> robot id (None: the one robot's) of the odometry topics."""
        if pattern is None:
            found = sorted(t for t, c in topics.items() if c.msgtype in ODOM_TYPES and t != gt_topic)
            return {found[0]: None} if found else {}
        pat = robot_pattern(pattern)
        if not pat.wild:
            if pattern not in topics:
                raise SourceError(f"{self.path}: no topic {pattern} (topics: {listing})")
            return {pattern: None}
        out = {t: ids[1] for t in sorted(topics) if topics[t].msgtype in ODOM_TYPES and (ids := pat.ids(t)) and ids[1]}
        if not out:
            raise SourceError(f"{self.path}: no odometry topic matches {pattern} (topics: {listing})")
        return out

    def _truth(self, reader, topics: dict, pattern: str, listing: str) -> GroundTruth:
        """One ground-truth topic, or one per robot (a pattern: the first robot's is ``trajectory``)."""
        pat = robot_pattern(pattern)
        if not pat.wild:
            return GroundTruth(self._read_truth(reader, topics, pattern, listing))
        found = {ids[1]: t for t in sorted(topics) if (ids := pat.ids(t)) and ids[1]}
        if not found:
            raise SourceError(f"{self.path}: no ground-truth topic matches {pattern} (topics: {listing})")
        robots = {r: self._read_truth(reader, topics, t, listing) for r, t in found.items()}
        return GroundTruth(next(iter(robots.values())), robots=robots if len(robots) > 1 else {})

    def _range_topics(self, topics: dict, pattern: str | None, listing: str) -> dict:
        """topic -> (anchor id, robot id) from its name (None: from the message)."""
        if pattern is None:
            found = sorted(t for t, c in topics.items() if _is_range_type(c))
            if not found:
                raise SourceError(f"{self.path}: no range topic found (topics: {listing}); "
                                  "name one with ?ranges=TOPIC or a pattern such as ?ranges=/uwb/*/distance")
            return {found[0]: (None, None)}
        pat = TopicPattern(pattern)
        if pat.wild and pat.regex is None:
            raise SourceError(f"bag option ranges={pattern}: a pattern names each of {{anchor}} and {{robot}} once")
        out = {t: ids for t in sorted(topics) if (ids := pat.ids(t)) is not None}
        if not out:
            raise SourceError(f"{self.path}: no topic matches {pattern} (topics: {listing})")
        return out

    def _read_truth(self, reader, topics: dict, gt_topic: str, listing: str) -> Trajectory:
        """The ground-truth topic's poses, in stamp order; a message that cannot be read is counted."""
        conn = topics.get(gt_topic)
        if conn is None:
            raise SourceError(f"{self.path}: no ground-truth topic {gt_topic} (topics: {listing})")
        if conn.msgtype not in GT_TYPES:
            raise SourceError(f"{self.path}: ground-truth topic {gt_topic} is {conn.msgtype}; expected one of "
                              "PoseStamped, PoseWithCovarianceStamped, Odometry, TransformStamped")
        rows = []
        self._gt_problems = getattr(self, "_gt_problems", 0)
        try:
            for c, bag_ns, raw in reader.messages(connections=[conn]):
                try:
                    msg = reader.deserialize(raw, c.msgtype)
                    rows.append((_stamp(msg, bag_ns), *truth_pose(msg, c.msgtype)))
                except Exception:  # noqa: BLE001 - counted below, with the bag's other problems
                    self._gt_problems += 1
        except Exception:  # noqa: BLE001 - a truncated bag: the truth read before the damage
            self._gt_problems += 1
        if not rows:
            raise SourceError(f"{self.path}: ground-truth topic {gt_topic} has no readable pose")
        a = np.array(sorted(rows))
        return Trajectory(a[:, 0], a[:, 1:4])

    @contextmanager
    def _reader(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:  # the constructor already reads a ROS 2 folder's metadata.yaml
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as e:  # rosbags raises several types for unreadable files
            if not self.path.is_dir():
                what = "not a readable bag"
            elif (self.path / "metadata.yaml").exists():
                what = "a damaged bag"
            else:
                what = "not a ROS 2 bag folder (no metadata.yaml)"
            raise SourceError(f"cannot read bag {self.path}: {what} ({one_line(e)})") from None
        try:
            yield reader
        finally:
            reader.close()

    def _rows(self):
        """(stamp, order, event, bag time) per usable message, in the bag's order."""
        odometry = {t: _OdometryIntegrator(self._odom_from, r) for t, r in self._odom_ids.items()}
        if getattr(self, "_gt_problems", 0):
            self.problems.add("undecodable message", f"{self.path}: {self._gt_problems} ground-truth message(s) "
                              "could not be read")
        with self._reader() as reader:
            wanted = [c for c in reader.connections if c.topic in self._range_ids or c.topic in self._odom_ids]
            try:
                for conn, bag_ns, raw in reader.messages(connections=wanted):
                    try:
                        msg = reader.deserialize(raw, conn.msgtype)
                        row = self._event(conn, msg, bag_ns, odometry)
                    except Exception as e:  # noqa: BLE001 - undecodable, or a message without the fields
                        self.problems.add("undecodable message",
                                          f"{self.path}: {conn.topic} message skipped ({one_line(e)})")
                        continue
                    if row is not None:
                        yield (*row, bag_ns * 1e-9)
            except Exception as e:  # a truncated bag: keep everything read before the damage
                self.problems.add("truncated bag", f"{self.path}: reading stopped early ({one_line(e)})")

    def _bad_stamp(self, r, ref_lag: float) -> bool:
        """A header stamp off the bag's receive time by over ``input.max_time_jump_s`` more than
        the others' is a bad stamp, dropped: sorted by stamp, one stamp of 1e9 s went last and
        made "1000000000 s of data"."""
        lag = r[0] - r[3]
        if abs(lag - ref_lag) <= self._max_skew_s:
            return False
        self.problems.add("bad header stamp", f"{self.path}: dropped a message stamped t={r[0]:.6f} s, "
                          f"{lag:.6g} s off its bag time (the others: {ref_lag:.6g} s; "
                          f"input.max_time_jump_s = {self._max_skew_s:g})")
        return True

    def _stream(self):
        """Events in header-stamp order (odometry before a range at the same stamp), streamed:
        a message leaves the buffer once the bag has moved ``max_skew_s`` past its stamp, which
        no later message can then precede without being a bad stamp itself."""
        rows = self._rows()
        warm = [r for _, r in zip(range(LAG_WARMUP), rows)]
        if len(warm) < 3:  # too few to say which stamp is the odd one
            yield from (r[2] for r in sorted(warm, key=lambda r: (r[0], r[1])))
            return
        ref_lag = float(np.median([r[0] - r[3] for r in warm]))
        heap: list = []
        seq = count()
        for r in chain(warm, rows):
            if self._bad_stamp(r, ref_lag):
                continue
            heapq.heappush(heap, (r[0], r[1], next(seq), r[2]))
            horizon = r[3] + ref_lag - self._max_skew_s
            while heap and heap[0][0] < horizon:
                yield heapq.heappop(heap)[3]
        while heap:
            yield heapq.heappop(heap)[3]

    def _event(self, conn, msg, bag_ns, odometry):
        """(t, order, event) or None for one message (odometry needs two to make an increment)."""
        t = _stamp(msg, bag_ns)
        ids = self._range_ids.get(conn.topic)
        if ids is not None:
            anchor, robot = ids
            anchor = anchor if anchor is not None else _anchor_id(msg)
            if robot is not None and anchor in self.robots:  # both ends are robots
                return t, 1, RobotRangeEvent(t, robot, anchor, float(msg.range))
            return t, 1, RangeEvent(t, anchor, float(msg.range), robot=robot)
        ev = odometry[conn.topic](msg, t)
        return None if ev is None else (t, 0, ev)

    def __iter__(self):
        self.problems.clear()
        return self._stream()


def open_bag(arg, options, config) -> Source:
    path = Path(arg)
    if not path.exists():
        raise SourceError(f"bag not found: {path}")
    known = {"ranges", "range_topic", "odom", "odom_topic", "odom_from", "gt", "robots"}
    unknown = set(options) - known
    if unknown:
        raise SourceError(f"unknown bag option '{sorted(unknown)[0]}' (known: {', '.join(sorted(known))})")
    odom_from = options.get("odom_from", "auto")
    if odom_from not in ODOM_FROM:
        raise SourceError(f"bag option odom_from must be one of {', '.join(ODOM_FROM)}, got {odom_from!r}")
    robots = [r.strip() for r in options.get("robots", "").split(",") if r.strip()]
    if "robots" in options and not robots:
        raise SourceError("bag option robots must name robot ids, comma-separated (robots=r1,r2)")
    limits = getattr(config, "input", None)
    return BagSource(path, options.get("ranges", options.get("range_topic")),
                     options.get("odom", options.get("odom_topic")), odom_from,
                     limits.max_time_jump_s if limits is not None else 10.0, options.get("gt") or None, robots)
