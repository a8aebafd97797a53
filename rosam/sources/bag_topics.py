"""Which topics of a bag hold what: range topics by a name pattern, ground truth by type.

A bag recorded as drivers publish it has one range topic per node pair, the ids in the name:
``/uwb/A3/distance`` or ``/uwb/tag1/A3/range``. The pattern names where the ids are:

    ranges=/uwb/*/distance              the * is the anchor id
    ranges=/uwb/{robot}/{anchor}/range  both named: the robot id becomes the range's tag

A pattern without ``*`` or ``{...}`` is one topic, its anchor id taken from the message (the
header's frame, ``anchor_`` dropped, or an ``anchor_id`` field).

Several robots. The odometry and ground-truth topics may be patterns as well, one topic per
robot, ``*`` or ``{robot}`` the robot id (``odom=/{robot}/odom``, ``gt=/vicon/*``). The robots are
the ids these patterns and the range pattern's ``{robot}`` find, plus those listed with
``robots=r1,r2`` (tags without odometry). A range topic whose pair names two robots, i.e. whose
``{anchor}`` (or ``*``) is a robot id (``/uwb/r1/r2/range`` with ``{robot}`` = r1), is a range
between robots: r1 measured its distance to r2.
"""
from __future__ import annotations

import math
import re

GT_TYPES = {
    "geometry_msgs/msg/PoseStamped": "pose", "geometry_msgs/PoseStamped": "pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose.pose", "geometry_msgs/PoseWithCovarianceStamped": "pose.pose",
    "nav_msgs/msg/Odometry": "pose.pose", "nav_msgs/Odometry": "pose.pose",
    "geometry_msgs/msg/TransformStamped": "transform", "geometry_msgs/TransformStamped": "transform",
}
_FIELD = re.compile(r"\{(anchor|robot|tag)\}")


class TopicPattern:
    """A range-topic pattern compiled to a regular expression over whole topic names."""

    def __init__(self, text: str):
        self.text = text
        self.wild = "*" in text or bool(_FIELD.search(text))
        named_anchor = "{anchor}" in text
        out, pos = [], 0
        for m in re.finditer(r"\*|\{(anchor|robot|tag)\}", text):
            out.append(re.escape(text[pos:m.start()]))
            if m.group(0) == "*":
                out.append("[^/]+" if named_anchor else "(?P<anchor>[^/]+)")
                named_anchor = True  # only the first * is the anchor
            else:
                name = "robot" if m.group(1) in ("robot", "tag") else "anchor"
                out.append(f"(?P<{name}>[^/]+)")
            pos = m.end()
        out.append(re.escape(text[pos:]))
        self.regex: re.Pattern[str] | None
        try:
            self.regex = re.compile("".join(out) + r"\Z")
        except re.error:  # a field named twice
            self.regex = None

    def ids(self, topic: str) -> tuple[str | None, str | None] | None:
        """(anchor id, robot id) the name gives (None where the message must say), or None
        when ``topic`` does not match."""
        if not self.wild:
            return (None, None) if topic == self.text else None
        m = self.regex.match(topic) if self.regex is not None else None
        if m is None:
            return None
        d = m.groupdict()
        return d.get("anchor"), d.get("robot")


def robot_pattern(text: str) -> TopicPattern:
    """A pattern over one topic per robot (odometry, ground truth): ``*`` is the robot id."""
    return TopicPattern(text.replace("*", "{robot}"))


def _get(msg, path: str):
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def truth_pose(msg, msgtype: str) -> tuple[float, float, float]:
    """(x, y, yaw) of a PoseStamped, PoseWithCovarianceStamped, Odometry or TransformStamped."""
    p = _get(msg, GT_TYPES[msgtype])
    pos = p.translation if hasattr(p, "translation") else p.position
    q = p.rotation if hasattr(p, "rotation") else p.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(pos.x), float(pos.y), yaw
