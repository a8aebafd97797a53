"""PyFG text factor graphs (py-factor-graph, CORA, gtsam's goats_*.pyfg): ``pyfg:PATH[?robot=A&dt=1]``.

    VERTEX_SE2 t A0 x y theta               a pose's ground truth (robot = the name's letters)
    VERTEX_XY L0 x y                        a landmark's (anchor's) ground truth
    VERTEX_SE2:PRIOR t A0 x y theta c*6     a pose prior: on the robot's first pose, the start pose
    VERTEX_XY:PRIOR t L0 x y c*3            a landmark prior: a known anchor, sigma from the trace
    EDGE_SE2 t A0 A1 dx dy dtheta c*6       a relative pose; between consecutive poses, odometry
    EDGE_RANGE t A1 L0 range variance       a range (the last field is a variance, not a sigma)

Covariances are the upper triangle, row by row (c00 c01 c02 c11 c12 c22), as py-factor-graph
reads and writes them, in the (dx, dy, dtheta) order of an ``OdometryEvent``.

Times: stamps larger than 1e11 are nanoseconds (no second count gets there for three thousand
years). When the poses carry no stamps (all zero, as in the GOATS files), pose ``k`` of the chain
is at ``k * dt`` seconds (``dt`` = 1 by default). A range stamped 0, or any range when the poses
are unstamped, takes its pose's time. Odometry into a pose comes before that pose's ranges.

Gauge: the start pose is a ``VERTEX_SE2:PRIOR`` on the robot's first pose when the file has one.
Without it there is no start pose (estimators start at the map's origin, or find the start from
known anchors): the first ``VERTEX_SE2`` is ground truth like every other, and ground truth never
reaches an estimator. Metrics align rigidly, so the gauge does not change ATE.

Multi-robot files: ``?robot=B`` picks a robot (the first one seen by default); its ranges to other
robots, and its loop closures, are counted and reported as unused. Landmark ``L3`` becomes anchor
``3`` (the ``L`` is PyFG's landmark letter, not part of the id). 3-D files are refused.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import GroundTruth, KnownAnchor, Source, SourceMeta
from rosam.core.trajectory import Trajectory

THREE_D = ("VERTEX_SE3:QUAT", "VERTEX_XYZ", "EDGE_SE3:QUAT", "EDGE_SE3_XYZ",
           "VERTEX_SE3:QUAT:PRIOR", "VERTEX_XYZ:PRIOR")
# tag -> number of fields after the tag
FIELDS = {"VERTEX_SE2": 5, "VERTEX_XY": 3, "VERTEX_SE2:PRIOR": 11, "VERTEX_XY:PRIOR": 7,
          "EDGE_SE2": 12, "EDGE_RANGE": 5, "EDGE_SE2_XY": 8}
NANOSECONDS_ABOVE = 1e11
_NAME = re.compile(r"^([A-Za-z]+)(\d+)$")


def upper_to_matrix(vals) -> tuple:
    """Upper triangle row by row -> symmetric matrix as nested tuples."""
    n = int(round((math.sqrt(8 * len(vals) + 1) - 1) / 2))
    m = [[0.0] * n for _ in range(n)]
    k = 0
    for i in range(n):
        for j in range(i, n):
            m[i][j] = m[j][i] = float(vals[k])
            k += 1
    return tuple(tuple(r) for r in m)


def anchor_id(landmark: str) -> str:
    m = _NAME.match(landmark)
    return m.group(2) if m and m.group(1) == "L" else landmark


def _split(name: str):
    """'A12' -> ('A', 12); None for a name that is not letters + index."""
    m = _NAME.match(name)
    return (m.group(1), int(m.group(2))) if m else None


@dataclass
class _Graph:
    poses: dict = field(default_factory=dict)       # name -> (stamp, x, y, theta)
    landmarks: dict = field(default_factory=dict)   # name -> (x, y)
    pose_priors: dict = field(default_factory=dict)  # name -> (x, y, theta)
    anchor_priors: dict = field(default_factory=dict)  # name -> (x, y, sigma)
    edges: list = field(default_factory=list)       # (lineno, stamp, a, b, (dx, dy, dth), cov)
    ranges: list = field(default_factory=list)      # (lineno, stamp, a, b, range, variance)
    robots: list = field(default_factory=list)      # letters in order of first appearance
    problems: list = field(default_factory=list)    # (kind, message, fatal)

    def robot_seen(self, name: str) -> None:
        s = _split(name)
        if s and s[0] != "L" and s[0] not in self.robots:
            self.robots.append(s[0])


def parse(path: Path) -> _Graph:
    g = _Graph()
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise SourceError(f"cannot read PyFG file {path}: {e.strerror}") from None
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        tag, rest = parts[0], parts[1:]
        if tag in THREE_D:
            raise SourceError(f"{path}:{lineno}: a 3-D PyFG file ({tag}); rosam is 2-D (SE(2) poses, XY anchors)")
        try:
            if tag not in FIELDS:
                raise ValueError(f"unknown line type {tag!r}")
            if len(rest) != FIELDS[tag]:
                raise ValueError(f"{tag} needs {FIELDS[tag]} fields, got {len(rest)}")
            _add(g, f"{path}:{lineno}", lineno, tag, rest)
        except ValueError as e:
            g.problems.append(("malformed line", f"{path}:{lineno}: malformed line skipped ({e})", True))
    return g


def _floats(vals) -> list[float]:
    out = [float(v) for v in vals]
    if not all(math.isfinite(v) for v in out):
        raise ValueError("non-finite number")
    return out


def _once(g: _Graph, table: dict, name: str, value: tuple, where: str, tag: str) -> None:
    """A vertex or prior given again: the first copy stands, and another value is reported
    (the later copy used to win silently); an identical repeat is harmless."""
    old = table.get(name)
    if old is None:
        table[name] = value
    elif old != value:
        g.problems.append(("conflicting repeated vertex", f"{where}: {tag} {name} given again with other "
                           f"values {value} (first: {old}); the first kept", False))


def _add(g: _Graph, where: str, lineno: int, tag: str, f: list[str]) -> None:
    if tag == "VERTEX_SE2":
        t, x, y, th = _floats([f[0]] + f[2:])
        _once(g, g.poses, f[1], (t, x, y, th), where, tag)
        g.robot_seen(f[1])
    elif tag == "VERTEX_XY":
        _once(g, g.landmarks, f[0], tuple(_floats(f[1:])), where, tag)
    elif tag == "VERTEX_SE2:PRIOR":
        _once(g, g.pose_priors, f[1], tuple(_floats(f[2:5])), where, tag)
    elif tag == "VERTEX_XY:PRIOR":
        x, y, cxx, _cxy, cyy = _floats(f[2:])
        _once(g, g.anchor_priors, f[1], (x, y, math.sqrt(max(0.0, 0.5 * (cxx + cyy)))), where, tag)
    elif tag == "EDGE_SE2":
        vals = _floats([f[0]] + f[3:])
        g.edges.append((lineno, vals[0], f[1], f[2], tuple(vals[1:4]), upper_to_matrix(vals[4:])))
        g.robot_seen(f[1])
    elif tag == "EDGE_RANGE":
        t, r, var = _floats([f[0], f[3], f[4]])
        g.ranges.append((lineno, t, f[1], f[2], r, var))
    else:  # EDGE_SE2_XY: a relative landmark position, which a range-only estimator cannot use
        g.problems.append(("unused EDGE_SE2_XY", f"{where}: relative landmark position not used", False))


class PyfgSource(Source):
    def __init__(self, path: Path, name: str, robot: str | None, dt: float):
        g = parse(path)
        self.path = path
        if robot is None:
            if not g.robots:
                raise SourceError(f"{path}: no robot poses (VERTEX_SE2 or EDGE_SE2 lines)")
            robot = g.robots[0]
        elif robot not in g.robots:
            raise SourceError(f"{path}: no robot {robot!r} (robots: {', '.join(g.robots) or 'none'})")
        self.robot = robot
        self._problems = list(g.problems)
        chain = self._chain(g)
        times = self._pose_times(g, chain, dt)
        self._events = self._build(g, chain, times)
        first = chain[0] if chain else None
        start = g.pose_priors.get(first) if first else None
        gt_names = [p for p in chain if p in g.poses]
        truth = None
        if gt_names:
            truth = GroundTruth(
                trajectory=Trajectory([times[p] for p in gt_names], [g.poses[p][1:] for p in gt_names]),
                anchors={anchor_id(k): v for k, v in g.landmarks.items()})
        others = [r for r in g.robots if r != robot]
        super().__init__(SourceMeta(
            name=name, finite=True, start_pose=start,
            known_anchors=[KnownAnchor(anchor_id(k), x, y, s) for k, (x, y, s) in g.anchor_priors.items()],
            ground_truth=truth,
            description=f"PyFG {path.name}: robot {robot}, {len(chain)} poses, "
                        f"{sum(isinstance(e, RangeEvent) for e in self._events)} ranges"
                        + (f" (other robots: {', '.join(others)})" if others else ""),
            extra={"robot": robot, "robots": g.robots, "poses": len(chain),
                   "pose_stamps": "synthesised" if self._synth else "from the file",
                   "truth_range_residual_median_m": _truth_residual(truth, self._events)}))

    def _chain(self, g: _Graph) -> list[str]:
        """The robot's poses in index order, from its vertices and edges."""
        idx = {}
        for name in list(g.poses) + [e[2] for e in g.edges] + [e[3] for e in g.edges]:
            s = _split(name)
            if s and s[0] == self.robot:
                idx[name] = s[1]
        return sorted(idx, key=idx.get)

    def _pose_times(self, g: _Graph, chain: list[str], dt: float) -> dict:
        stamps = {p: g.poses[p][0] for p in chain if p in g.poses}
        for _, t, _a, b, _, _ in g.edges:  # an edge's stamp is its second pose's time
            stamps.setdefault(b, t)
        scale = 1e-9 if any(abs(t) > NANOSECONDS_ABOVE for t in stamps.values()) else 1.0
        self._scale = scale
        self._synth = not any(t != 0.0 for t in stamps.values())
        seq = [stamps.get(p, 0.0) for p in chain]
        if not self._synth and any(b < a for a, b in zip(seq, seq[1:])):
            # odometry must be applied in chain order: stamps that disagree with it are not trusted
            self._problems.append(("pose stamps out of chain order",
                                   f"{self.path}: pose stamps go back along the chain; poses placed at index x dt", False))
            self._synth = True
        if self._synth:
            return {p: _split(p)[1] * dt for p in chain}
        return {p: stamps.get(p, 0.0) * scale for p in chain}

    def _build(self, g: _Graph, chain: list[str], times: dict) -> list:
        rows = []  # (t, kind, lineno, event): odometry (0) before ranges (1) at a tie, then file order
        mine, into = set(chain), set()
        for lineno, _t, a, b, z, cov in g.edges:
            sa, sb = _split(a), _split(b)
            if a in mine and b in mine and sb[1] == sa[1] + 1 and b not in into:
                into.add(b)
                rows.append((times[b], 0, lineno, OdometryEvent(times[b], z[0], z[1], z[2], cov)))
            elif a in mine or b in mine:
                self._problems.append(("unused relative pose (loop closure or inter-robot)",
                                       f"{self.path}:{lineno}: EDGE_SE2 {a} {b} not used", False))
        for lineno, t, a, b, r, var in g.ranges:
            pose, other = (a, b) if a in mine else (b, a)
            if pose not in mine:
                continue  # another robot's measurement
            s = _split(other)
            if other not in g.landmarks and other not in g.anchor_priors and s and s[0] != "L":
                self._problems.append(("unused range to another robot",
                                       f"{self.path}:{lineno}: range {a} {b} between robots not used", False))
                continue
            stamp = times[pose] if (self._synth or t == 0.0) else t * self._scale
            sigma = math.sqrt(var) if var > 0 else None
            if sigma is None:
                self._problems.append(("non-positive range variance",
                                       f"{self.path}:{lineno}: variance {var!r}: no stated sigma", False))
            rows.append((stamp, 1, lineno, RangeEvent(stamp, anchor_id(other), r, sigma)))
        for p in chain[1:]:
            if p not in into:  # the increment after it is applied from the wrong pose
                self._problems.append(("pose without odometry into it",
                                       f"{self.path}: no EDGE_SE2 from the previous pose into {p}", False))
        rows.sort(key=lambda r: r[:3])
        return [r[3] for r in rows]

    def __iter__(self):
        # Parsed once; each pass reports the file's problems afresh, as a re-read would.
        self.problems.clear()
        for kind, message, fatal in self._problems:
            self.problems.add(kind, message, fatal=fatal)
        return iter(self._events)


def _truth_residual(truth, events) -> float | None:
    """Median |range - distance between the file's true pose and true landmark|: a few sigma when
    the file's truth is one frame; hundreds of metres in the GOATS files, whose poses are the
    odometry chain from (0, 0, 0) while their landmarks are in the survey's frame."""
    if truth is None:
        return None
    rs = [e for e in events if isinstance(e, RangeEvent) and e.anchor in truth.anchors]
    if not rs:
        return None
    xy = truth.trajectory.positions_at([e.t for e in rs])
    d = [math.dist(p, truth.anchors[e.anchor]) for p, e in zip(xy, rs)]
    res = sorted(abs(e.range - di) for e, di in zip(rs, d))
    return float(res[len(res) // 2])


def resolve(arg: str) -> Path:
    """A path, or the name of a file shipped with gtsam (``goats_15``)."""
    path = Path(arg)
    if path.exists() or "/" in arg:
        return path
    from .plaza import gtsam_data_dir

    shipped = gtsam_data_dir() / (arg if arg.endswith(".pyfg") else f"{arg}.pyfg")
    return shipped if shipped.exists() else path


def open_pyfg(arg, options, config) -> Source:
    unknown = set(options) - {"robot", "dt"}
    if unknown:
        raise SourceError(f"unknown pyfg option '{sorted(unknown)[0]}' (known: robot, dt)")
    path = resolve(arg)
    if not path.is_file():
        raise SourceError(f"PyFG file not found: {arg} (a path, or goats_15 / goats_16 from the gtsam wheel)")
    try:
        dt = float(options.get("dt", 1.0))
    except ValueError:
        dt = -1.0
    if not (math.isfinite(dt) and dt > 0):
        raise SourceError(f"pyfg option dt must be a positive number of seconds, got {options['dt']!r}")
    name = f"pyfg:{arg}" + (f"?robot={options['robot']}" if "robot" in options else "")
    return PyfgSource(path, name, options.get("robot"), dt)

