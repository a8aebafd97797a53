"""Event validation: the one definition of a plausible event, used by every source's stream.

An event reaches an estimator only if its values are of the right type, finite, and within
magnitudes a real robot can produce (``EventLimits``, the ``[input]`` config section). A
value outside them is not data: a range of 1e6 m or a heading change of 1e9 rad made both
estimators quietly use nothing, and a range of 1e300 overflowed the smoother's cost to inf.
Each rejection is counted by kind (``Problems``) with a message naming the value.
Pure Python, so the EKF's side of the code base may use it too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .events import Event, OdometryEvent, RangeEvent, RobotRangeEvent, event_key
from .knob import knob


@dataclass
class EventLimits:
    """The ``[input]`` section: what a plausible event looks like."""

    max_range_m: float = knob(1.0e4, lo=0.0, lo_open=True, why=(
        "a range over 10 km is no UWB, radio or acoustic beacon's; 1e6 m ranges made both "
        "estimators reject every range silently"))
    max_range_step_m: float = knob(100.0, lo=0.0, lo_open=True, why=(
        "a range further than this (plus max_range_rate_mps per second) from its anchor's last "
        "one is a corrupt reading, not NLOS (metres of bias): 9999 m ranges among 3 m ones were "
        "all taken"))
    max_range_rate_mps: float = knob(50.0, lo=0.0, why=(
        "how fast a range to one anchor may change (m/s): faster than any robot here moves"))
    max_odom_distance_m: float = knob(100.0, lo=0.0, lo_open=True, why=(
        "one odometry increment longer than 100 m is a corrupt line, not a wheel"))
    max_odom_turn_rad: float = knob(4.0 * math.pi, lo=0.0, lo_open=True, why=(
        "one increment turning more than two full turns is a corrupt line (1e9 rad was taken)"))
    max_time_s: float = knob(1.0e10, lo=0.0, lo_open=True, why=(
        "stamps past year 2286 in Unix seconds are corrupt; their differences lose all precision"))
    max_time_jump_s: float = knob(10.0, lo=0.0, lo_open=True, why=(
        "a stamp more than this ahead of the last event is held until the next events agree "
        "with it; if they go on from before it, it is dropped as a bad stamp: one event at "
        "t = 1e9 mid-log made 81 % of the log look like time going backwards"))
    max_time_jump_events: int = knob(16, lo=1, hi=100_000, why=(
        "how many events after a jump forward are held (memory) before the jump counts as a real "
        "gap; a burst of bad stamps longer than this is taken as the new time"))
    min_range_sigma_m: float = knob(1.0e-3, lo=0.0, why=(
        "a range's own stated sigma under 1 mm is no UWB, radio or acoustic ranger's: sigma 1e-6 "
        "on every range made both estimators reject them all, silently; such a sigma is ignored"))
    max_anchor_id_chars: int = knob(64, lo=1, hi=1 << 20, why=(
        "an anchor id longer than this is a corrupt field: a 64 MB id made a 134 MB metrics.json"))
    drop_duplicates: bool = knob(True, why=(
        "an event repeated verbatim (same time, same values) is a doubled log line: every "
        "odometry increment counted twice took a sim run from 0.02 to 5.3 m ATE"))


DEFAULT_LIMITS = EventLimits()
# What an estimator checks on its own: no plausibility limits, which are the stream's
# ``[input]`` settings (the runner applies them) and which the estimator does not know.
NO_LIMITS = EventLimits(max_range_m=math.inf, max_range_step_m=math.inf, max_odom_distance_m=math.inf, max_odom_turn_rad=math.inf,
                        max_time_s=math.inf, max_time_jump_s=math.inf, min_range_sigma_m=0.0, max_anchor_id_chars=1 << 62,
                        drop_duplicates=False)


def is_number(value) -> bool:
    """A real number: int or float, never a bool (JSON `true`) or a string ("4.2")."""
    return type(value) is float or (isinstance(value, (int, float)) and not isinstance(value, bool))


def _finite(v) -> bool:
    # a plain float first: the every-event case of the per-event checks
    return math.isfinite(v) if type(v) is float else is_number(v) and math.isfinite(v)


def number(value, what: str) -> float:
    """``value`` as a float, or ValueError naming ``what``: log readers call this instead of
    ``float()``, which takes "4.2" and True."""
    if not is_number(value):
        raise ValueError(f"{what} must be a number, got {value!r}")
    return float(value)


def event_problem(ev, limits: EventLimits = DEFAULT_LIMITS) -> tuple[str, str] | None:
    """(kind, message) when ``ev`` is not a plausible event, else None. The kinds are the
    counters of ``Problems``; messages say what was dropped and why."""
    if not isinstance(ev, (RangeEvent, OdometryEvent, RobotRangeEvent)):
        return "unknown event", f"dropped an event of type {type(ev).__name__}"
    if not _finite(ev.t):
        return "non-finite time", f"dropped an event with time {ev.t!r}"
    if abs(ev.t) > limits.max_time_s:
        return "implausible time", f"dropped an event at t={ev.t!r} (|t| > input.max_time_s = {limits.max_time_s:g})"
    if isinstance(ev, RangeEvent):
        return _range_problem(ev, limits)
    if isinstance(ev, RobotRangeEvent):
        return _robot_range_problem(ev, limits)
    return _odometry_problem(ev, limits)


def _robot_range_problem(ev: RobotRangeEvent, limits: EventLimits) -> tuple[str, str] | None:
    for rid in (ev.robot, ev.other):
        if not isinstance(rid, str) or not rid.strip() or len(rid) > limits.max_anchor_id_chars:
            return "invalid robot id", f"dropped a robot-to-robot range at t={ev.t:.3f} with robot id {_short(rid)}"
    if ev.robot == ev.other:
        return "invalid robot id", f"dropped a range from robot {_short(ev.robot)} to itself at t={ev.t:.3f}"
    return _range_value_problem(ev, f"between robots {ev.robot} and {ev.other}", limits)


def _range_problem(ev: RangeEvent, limits: EventLimits) -> tuple[str, str] | None:
    if not isinstance(ev.anchor, str) or not ev.anchor.strip():
        return "invalid anchor id", f"dropped a range at t={ev.t:.3f} with anchor id {_short(ev.anchor)}"
    if len(ev.anchor) > limits.max_anchor_id_chars:
        return "invalid anchor id", (f"dropped a range at t={ev.t:.3f} with an anchor id of {len(ev.anchor)} "
                                     f"characters ({_short(ev.anchor)}; input.max_anchor_id_chars = "
                                     f"{limits.max_anchor_id_chars})")
    return _range_value_problem(ev, f"to anchor {ev.anchor}", limits)


def _range_value_problem(ev, ends: str, limits: EventLimits) -> tuple[str, str] | None:
    """A range value that is not a distance (NaN, negative) or past ``max_range_m``; ``ends``
    says what it joins, for the message."""
    if not _finite(ev.range) or ev.range < 0.0:
        return "invalid range", f"dropped range {ev.range!r} {ends} at t={ev.t:.3f}"
    if ev.range > limits.max_range_m:
        return "implausible range", (f"dropped range {ev.range:g} m {ends} at t={ev.t:.3f} "
                                     f"(over input.max_range_m = {limits.max_range_m:g})")
    return None


def _short(v, n: int = 40) -> str:
    """A value for a message: its repr cut to ``n`` characters (a 64 MB id once went verbatim)."""
    r = repr(v)
    return r if len(r) <= n else r[:n] + f"...({len(r)} chars)"


def _odometry_problem(ev: OdometryEvent, limits: EventLimits) -> tuple[str, str] | None:
    if not (_finite(ev.dx) and _finite(ev.dy) and _finite(ev.dtheta)):
        return "invalid odometry", (f"dropped odometry at t={ev.t:.3f} with a non-finite or non-numeric "
                                    f"value ({ev.dx!r}, {ev.dy!r}, {ev.dtheta!r})")
    if ev.cov is not None and not _covariance_ok(ev.cov):
        return "invalid odometry covariance", (f"dropped odometry at t={ev.t:.3f}: its covariance is not a "
                                               "finite, symmetric, positive definite 3x3")
    dist = math.hypot(ev.dx, ev.dy)
    if dist > limits.max_odom_distance_m or abs(ev.dtheta) > limits.max_odom_turn_rad:
        return "implausible odometry", (f"dropped odometry at t={ev.t:.3f}: distance {dist:g} m, "
                                        f"heading change {ev.dtheta:g} rad (limits input.max_odom_distance_m "
                                        f"= {limits.max_odom_distance_m:g}, max_odom_turn_rad = "
                                        f"{limits.max_odom_turn_rad:g})")
    return None


def _covariance_ok(cov) -> bool:
    try:
        rows = [[float(v) for v in row] for row in cov]
    except (TypeError, ValueError):
        return False
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        return False
    if not all(math.isfinite(v) for r in rows for v in r):
        return False
    symmetric = all(abs(rows[i][j] - rows[j][i]) <= 1e-9 * (1.0 + abs(rows[i][j]))
                    for i in range(3) for j in range(i))
    return symmetric and _positive_definite(rows)


def _positive_definite(a) -> bool:
    """Cholesky of a 3x3, written out (no numpy here): a covariance with c01 = 1 on a unit
    diagonal claims dx and dy are one number, and was taken as information on both."""
    l00 = a[0][0]
    if not l00 > 0.0:
        return False
    l00 = math.sqrt(l00)
    l10, l20 = a[1][0] / l00, a[2][0] / l00
    d1 = a[1][1] - l10 * l10
    if not d1 > 1e-12 * a[1][1]:
        return False
    l11 = math.sqrt(d1)
    l21 = (a[2][1] - l20 * l10) / l11
    d2 = a[2][2] - l20 * l20 - l21 * l21
    return d2 > 1e-12 * a[2][2]


def range_sigma_problem(ev: RangeEvent, limits: EventLimits = NO_LIMITS) -> bool:
    """A range's own sigma that cannot be used (non-numeric, non-finite, not positive, or, with
    the stream's ``limits``, under ``min_range_sigma_m``)."""
    s = ev.sigma
    return s is not None and not (_finite(s) and s > 0.0 and s >= limits.min_range_sigma_m)


def usable(ev) -> bool:
    """Whether an estimator can use ``ev`` at all (types, finite values, a range >= 0 and its
    own sigma, if any, positive): the check an estimator runs per event for callers that feed
    it without the stream guard. ``event_problem`` without the plausibility limits."""
    if type(ev) is OdometryEvent and ev.cov is None:  # the every-event case, written out
        t, dx, dy, dth = ev.t, ev.dx, ev.dy, ev.dtheta
        if type(t) is float and type(dx) is float and type(dy) is float and type(dth) is float:
            isfinite = math.isfinite
            return isfinite(t) and isfinite(dx) and isfinite(dy) and isfinite(dth)
    return event_problem(ev, NO_LIMITS) is None and not (type(ev) in (RangeEvent, RobotRangeEvent)
                                                          and range_sigma_problem(ev))


class DuplicateFilter:
    """Finds events repeated verbatim: the same time and the same values. Events arrive in
    non-decreasing time, so only the keys seen at the current time need remembering."""

    def __init__(self):
        self._t = None
        self._keys: set[str] = set()

    def seen(self, ev: Event, key: str | None = None) -> bool:
        """``key``: ``event_key(ev)`` when the caller has it already."""
        if ev.t != self._t:
            self._t, self._keys = ev.t, set()
        key = key if key is not None else event_key(ev)
        if key in self._keys:
            return True
        self._keys.add(key)
        return False


def pose_problem(pose) -> str | None:
    """A start pose must be three finite numbers (x, y in metres, theta in radians)."""
    if pose is None:
        return None
    if len(pose) != 3 or not all(_finite(v) for v in pose):
        return f"start pose must be three finite numbers x, y, theta, got {tuple(pose)!r}"
    return None


def anchors_problem(anchors) -> str | None:
    """Known anchors: non-empty unique ids, finite positions, a finite sigma >= 0."""
    seen = set()
    for a in anchors:
        if not isinstance(a.id, str) or not a.id.strip():
            return f"known anchor with an empty id at ({a.x!r}, {a.y!r})"
        if len(a.id) > DEFAULT_LIMITS.max_anchor_id_chars:
            return (f"known anchor id of {len(a.id)} characters ({_short(a.id)}; over "
                    f"input.max_anchor_id_chars = {DEFAULT_LIMITS.max_anchor_id_chars})")
        if a.id in seen:
            return f"known anchor {a.id} given twice"
        seen.add(a.id)
        if not (_finite(a.x) and _finite(a.y)):
            return f"known anchor {a.id} has a non-finite position ({a.x!r}, {a.y!r})"
        if not (_finite(a.sigma) and a.sigma >= 0.0):
            return f"known anchor {a.id} has sigma {a.sigma!r}; it must be a finite number >= 0"
    return None


def meta_problem(meta) -> str | None:
    """What is wrong with a source's metadata that estimators read (start pose, anchors)."""
    return pose_problem(meta.start_pose) or anchors_problem(meta.known_anchors)
