"""The events every source yields and every estimator consumes.

Events are small immutable records with a time in seconds on one clock (seed failure case 5:
one clock everywhere). A source yields them in non-decreasing time.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Union


@dataclass(frozen=True, slots=True)
class Signal:
    """How well a range was received, in the device's own terms, when the device says: for
    NLOS weighting by the estimators, and kept in logs. Every field is optional.

    ``rx_dbm`` the received (total) power, dBm (DW1000/DW3000 RX power, LinkTrack rx_rssi,
    TREK1000 and Makerfabs RX power prints, FiRa RSSI); ``fp_dbm`` the first-path power, dBm
    (LinkTrack fp_rssi): a first path much weaker than the total is the classic NLOS sign;
    ``quality`` the device's own 0-100 quality factor (DWM1001 `dq`/`qf`); ``nlos`` the
    device's own line-of-sight verdict (FiRa ``nlos``: 1 = not in line of sight).
    """

    rx_dbm: float | None = None
    fp_dbm: float | None = None
    quality: float | None = None
    nlos: bool | None = None

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__ if getattr(self, k) is not None}

    @classmethod
    def of(cls, rx_dbm=None, fp_dbm=None, quality=None, nlos=None) -> "Signal | None":
        """A Signal, or None when the device gave none of it (so events stay as they were)."""
        if rx_dbm is None and fp_dbm is None and quality is None and nlos is None:
            return None
        return cls(rx_dbm, fp_dbm, quality, nlos)


@dataclass(frozen=True, slots=True)
class RangeEvent:
    """One range from a robot to an anchor.

    ``anchor`` is a string because real ids are often hex short addresses (``0CA8``).
    ``sigma`` is the measurement's own standard deviation in metres when the device or the
    log gives one; estimators fall back to their configured range noise otherwise.
    ``robot`` is the id of the robot, or of the tag (a robot's radio), that measured it; None
    for a stream of one robot that names none. One stream can carry several robots' ranges
    (a multi-robot PyFG file, TREK1000 and LinkTrack anchor frames with several tags).
    ``signal`` is the signal quality the device reported with it (``Signal``), else None.
    """

    t: float
    anchor: str
    range: float
    sigma: float | None = None
    robot: str | None = None
    signal: Signal | None = None


@dataclass(frozen=True, slots=True)
class RobotRangeEvent:
    """One range between two robots (or tags) at time ``t``: from ``robot`` to ``other``.

    Multi-robot range-aided SLAM (CORA-style PyFG ``EDGE_RANGE A12 B40``) and tag-to-tag UWB
    distances. An estimator of one robot never sees one: the runner's per-robot wrapper counts
    and drops them (rosam.multirobot)."""

    t: float
    robot: str
    other: str
    range: float
    sigma: float | None = None
    signal: Signal | None = None


@dataclass(frozen=True, slots=True)
class OdometryEvent:
    """The robot's motion since the previous odometry event: an SE(2) increment in the body
    frame of the previous pose.

    ``dx`` is forward, ``dy`` to the left (a vehicle that slips or moves sideways says so),
    ``dtheta`` the heading change (rad) over the interval ending at ``t``. ``cov`` is the
    increment's own 3x3 covariance in the same (dx, dy, dtheta) order when the source states
    one (a PyFG edge, a ROS twist covariance), else None and estimators use their own noise
    model. Wheel odometry (arc length, heading change) is built with ``unicycle``.
    """

    t: float
    dx: float
    dy: float
    dtheta: float
    cov: tuple | None = None  # 3x3 as a tuple of three 3-tuples, or None
    robot: str | None = None  # whose odometry: None for a stream of one robot that names none

    @classmethod
    def unicycle(cls, t: float, distance: float, dheading: float, robot: str | None = None) -> "OdometryEvent":
        """Differential-drive odometry: ``distance`` of signed arc length with the heading at
        the middle of the interval (exact for a constant-curvature arc to second order)."""
        mid = 0.5 * dheading
        return cls(t, distance * math.cos(mid), distance * math.sin(mid), dheading, robot=robot)

    @property
    def distance(self) -> float:
        """Signed length of the straight-line motion (negative when driving backwards)."""
        return math.copysign(math.hypot(self.dx, self.dy), self.dx)

    @property
    def dheading(self) -> float:
        return self.dtheta

    def cov_matrix(self):
        """``cov`` as a (3, 3) numpy array, or None."""
        if self.cov is None:
            return None
        import numpy as np
        return np.asarray(self.cov, dtype=float).reshape(3, 3)


Event = Union[RangeEvent, OdometryEvent, RobotRangeEvent]


def event_key(event: Event) -> str:
    """A canonical text form of an event, used to hash the stream an estimator consumed."""
    if isinstance(event, RangeEvent):
        key = f"R {event.t!r} {event.anchor} {event.range!r} {event.sigma!r}"
        # Without a robot or a signal the key is what it always was, so stream hashes of old
        # runs still match.
        if event.robot is not None:
            key = f"{key} tag={event.robot}"
        return key if event.signal is None else f"{key} signal={event.signal.as_dict()!r}"
    if isinstance(event, RobotRangeEvent):
        key = f"RR {event.t!r} {event.robot} {event.other} {event.range!r} {event.sigma!r}"
        return key if event.signal is None else f"{key} signal={event.signal.as_dict()!r}"
    key = f"O {event.t!r} {event.dx!r} {event.dy!r} {event.dtheta!r}"
    key = key if event.cov is None else f"{key} {event.cov!r}"
    return key if event.robot is None else f"{key} robot={event.robot}"
