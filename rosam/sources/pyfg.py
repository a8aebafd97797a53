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

Robots: a pose's letters are its robot (``A12``: robot ``A``, pose 12). A file of several robots
gives all of them by default: every event names its robot, an ``EDGE_RANGE`` between two robots'
poses (``A12 B40``) is a ``RobotRangeEvent`` at its own stamp (stamped 0, or in an unstamped file,
at the first-named pose's time; counted when the other pose is at another time), and the metadata
carries ``robots``, each robot's truth (``GroundTruth.robots``) and each start pose (a prior on
its first pose). ``?robot=B`` keeps one robot as a one-robot stream, as does a file of one robot:
events name no robot, and ranges to other robots and loop closures are counted as unused. A range
naming a robot with no pose in the file, or two poses of one robot, is counted and not used.
Landmark ``L3`` becomes anchor ``3`` (the ``L`` is PyFG's landmark letter, not part of the id).
3-D files are refused.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent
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


class _Chain:
    """One robot's poses in index order, their times, and how the times were found (``scale``:
    1e-9 for nanosecond stamps; ``synth``: placed at index x dt)."""

    def __init__(self, robot: str, poses: list[str], times: dict, scale: float, synth: bool):
        self.robot, self.poses, self.times, self.scale, self.synth = robot, poses, times, scale, synth

    def range_time(self, pose: str, t: float) -> float:
        """A range's time: its own stamp, or its pose's when stamped 0 or in an unstamped file."""
        return self.times[pose] if (self.synth or t == 0.0) else t * self.scale


class PyfgSource(Source):
    """One robot (``robot`` named, or a file of one robot): events name no robot, as a one-robot
    stream. Several robots (the default for a file of several): events name their robot
    (its letters), ranges between two robots' poses are ``RobotRangeEvent``s, and the metadata
    carries each robot's truth and start pose."""

    def __init__(self, path: Path, name: str, robot: str | None, dt: float):
        g = parse(path)
        self.path = path
        if robot is None:
            if not g.robots:
                raise SourceError(f"{path}: no robot poses (VERTEX_SE2 or EDGE_SE2 lines)")
        elif robot not in g.robots:
            raise SourceError(f"{path}: no robot {robot!r} (robots: {', '.join(g.robots) or 'none'})")
        robots = [robot] if robot is not None else list(g.robots)
        self.robot = robots[0]
        self.multi = len(robots) > 1
        self._problems = list(g.problems)
        chains = [self._chain(g, r, dt) for r in robots]
        self._events = self._build(g, chains)
        truths = {c.robot: Trajectory([c.times[p] for p in c.poses if p in g.poses],
                                      [g.poses[p][1:] for p in c.poses if p in g.poses])
                  for c in chains if any(p in g.poses for p in c.poses)}
        truth = None
        if truths:
            truth = GroundTruth(trajectory=truths.get(self.robot, Trajectory.empty()),
                                anchors={anchor_id(k): v for k, v in g.landmarks.items()},
                                robots=truths if self.multi else {})
        starts = {c.robot: g.pose_priors[c.poses[0]] for c in chains if c.poses and c.poses[0] in g.pose_priors}
        super().__init__(SourceMeta(
            name=name, finite=True, start_pose=starts.get(self.robot),
            known_anchors=[KnownAnchor(anchor_id(k), x, y, s) for k, (x, y, s) in g.anchor_priors.items()],
            ground_truth=truth,
            description=self._describe(g, chains),
            extra={"robot": None if self.multi else self.robot, "robots": g.robots,
                   "poses": {c.robot: len(c.poses) for c in chains} if self.multi else len(chains[0].poses),
                   "pose_stamps": _stamps_kind(chains, self.multi),
                   "truth_range_residual_median_m": _truth_residual(truth, self._events)}
                  | ({"robot_first_event_s": self._first_seen()} if self.multi else {}),
            robots=robots if self.multi else [],
            start_poses=starts if self.multi else {}))

    def _describe(self, g: _Graph, chains: list[_Chain]) -> str:
        n_ranges = sum(isinstance(e, RangeEvent) for e in self._events)
        if not self.multi:
            others = [r for r in g.robots if r != self.robot]
            return (f"PyFG {self.path.name}: robot {self.robot}, {len(chains[0].poses)} poses, {n_ranges} ranges"
                    + (f" (other robots: {', '.join(others)})" if others else ""))
        n_between = sum(isinstance(e, RobotRangeEvent) for e in self._events)
        poses = ", ".join(f"{c.robot} {len(c.poses)}" for c in chains)
        return (f"PyFG {self.path.name}: robots {', '.join(c.robot for c in chains)} (poses {poses}), "
                f"{n_ranges} ranges to anchors, {n_between} between robots")

    def _first_seen(self) -> dict[str, float]:
        """Each robot's first event time: a robot that joins late says so here."""
        first: dict[str, float] = {}
        for e in self._events:
            for r in ((e.robot, e.other) if isinstance(e, RobotRangeEvent) else (e.robot,)):
                first.setdefault(r, e.t)
        return first

    def _chain(self, g: _Graph, robot: str, dt: float) -> _Chain:
        """The robot's poses in index order (from its vertices and edges), and their times."""
        idx = {}
        for name in list(g.poses) + [e[2] for e in g.edges] + [e[3] for e in g.edges]:
            s = _split(name)
            if s and s[0] == robot:
                idx[name] = s[1]
        chain = sorted(idx, key=idx.get)
        stamps = {p: g.poses[p][0] for p in chain if p in g.poses}
        for _, t, _a, b, _, _ in g.edges:  # an edge's stamp is its second pose's time
            stamps.setdefault(b, t)
        scale = 1e-9 if any(abs(t) > NANOSECONDS_ABOVE for t in stamps.values()) else 1.0
        synth = not any(t != 0.0 for t in stamps.values())
        seq = [stamps.get(p, 0.0) for p in chain]
        if not synth and any(b < a for a, b in zip(seq, seq[1:])):
            # odometry must be applied in chain order: stamps that disagree with it are not trusted
            whose = f" of robot {robot}" if self.multi else ""
            self._problems.append(("pose stamps out of chain order",
                                   f"{self.path}: pose stamps{whose} go back along the chain; poses placed at index x dt",
                                   False))
            synth = True
        times = {p: _split(p)[1] * dt for p in chain} if synth else {p: stamps.get(p, 0.0) * scale for p in chain}
        return _Chain(robot, chain, times, scale, synth)

    def _build(self, g: _Graph, chains: list[_Chain]) -> list:
        rows = []  # (t, kind, lineno, event): odometry (0) before ranges (1) at a tie, then file order
        owner = {p: c for c in chains for p in c.poses}
        into = set()
        for lineno, _t, a, b, z, cov in g.edges:
            ca, cb = owner.get(a), owner.get(b)
            if ca is not None and ca is cb and _split(b)[1] == _split(a)[1] + 1 and b not in into:
                into.add(b)
                t = ca.times[b]
                rows.append((t, 0, lineno, OdometryEvent(t, z[0], z[1], z[2], cov, robot=self._tag(ca))))
            elif ca is not None or cb is not None:
                self._problems.append(("unused relative pose (loop closure or inter-robot)",
                                       f"{self.path}:{lineno}: EDGE_SE2 {a} {b} not used", False))
        for lineno, t, a, b, r, var in g.ranges:
            row = self._range(g, owner, lineno, t, a, b, r, var)
            if row is not None:
                rows.append(row)
        for c in chains:
            for p in c.poses[1:]:
                if p not in into:  # the increment after it is applied from the wrong pose
                    self._problems.append(("pose without odometry into it",
                                           f"{self.path}: no EDGE_SE2 from the previous pose into {p}", False))
        rows.sort(key=lambda r: r[:3])
        return [r[3] for r in rows]

    def _tag(self, chain: _Chain) -> str | None:
        return chain.robot if self.multi else None

    def _range(self, g: _Graph, owner: dict, lineno: int, t: float, a: str, b: str, r: float, var: float):
        """The row of one EDGE_RANGE, or None (another robot's, or unusable: counted)."""
        where = f"{self.path}:{lineno}"
        if a not in owner and b not in owner:
            if self.multi and (_robot_name(g, a) or _robot_name(g, b)):
                self._problems.append(("range naming a robot with no poses",
                                       f"{where}: range {a} {b} names a robot with no pose in the file; not used", False))
            return None  # in a one-robot run: another robot's measurement
        pose, other = (a, b) if a in owner else (b, a)
        chain, other_chain = owner[pose], None
        if _robot_name(g, other):
            other_chain = owner.get(other)
            problem = self._between_robots_problem(chain, other_chain)
            if problem is not None:
                self._problems.append((problem[0], f"{where}: range {a} {b} {problem[1]}", False))
                return None
        stamp = chain.range_time(pose, t)
        sigma = math.sqrt(var) if var > 0 else None
        if sigma is None:
            self._problems.append(("non-positive range variance", f"{where}: variance {var!r}: no stated sigma", False))
        if other_chain is None:
            return stamp, 1, lineno, RangeEvent(stamp, anchor_id(other), r, sigma, robot=self._tag(chain))
        if (chain.synth or t == 0.0) and abs(other_chain.times[other] - stamp) > 1e-6:
            self._problems.append(("robot-to-robot range between poses at different times",
                                   f"{where}: range {a} {b} takes {pose}'s time {stamp:.6g} s; {other} is at "
                                   f"{other_chain.times[other]:.6g} s", False))
        return stamp, 1, lineno, RobotRangeEvent(stamp, chain.robot, other_chain.robot, r, sigma)

    def _between_robots_problem(self, chain: _Chain, other: _Chain | None) -> tuple[str, str] | None:
        """Why a range between two robots' names is not used (kind, what), or None."""
        if not self.multi:
            return "unused range to another robot", "between robots not used"
        if other is None:
            return "range naming a robot with no poses", "names a robot with no pose in the file; not used"
        if other is chain:
            return "range between two poses of one robot", "not used"
        return None

    def __iter__(self):
        # Parsed once; each pass reports the file's problems afresh, as a re-read would.
        self.problems.clear()
        for kind, message, fatal in self._problems:
            self.problems.add(kind, message, fatal=fatal)
        return iter(self._events)


def _robot_name(g: _Graph, name: str) -> bool:
    """A robot's pose name (letters + index, not a landmark's): the other end of a range."""
    s = _split(name)
    return name not in g.landmarks and name not in g.anchor_priors and bool(s) and s[0] != "L"


def _stamps_kind(chains: list[_Chain], multi: bool):
    kinds = {c.robot: "synthesised" if c.synth else "from the file" for c in chains}
    return kinds if multi else kinds[chains[0].robot]


def _truth_residual(truth, events) -> float | None:
    """Median |range - distance between the file's true pose and true landmark|: a few sigma when
    the file's truth is one frame; hundreds of metres in the GOATS files, whose poses are the
    odometry chain from (0, 0, 0) while their landmarks are in the survey's frame. Each robot's
    ranges against its own truth."""
    if truth is None:
        return None
    res = []
    for robot in dict.fromkeys(e.robot for e in events if isinstance(e, RangeEvent)):
        traj = truth.trajectory if robot is None else truth.robots.get(robot)
        rs = [e for e in events if isinstance(e, RangeEvent) and e.robot == robot and e.anchor in truth.anchors]
        if traj is None or not len(traj) or not rs:
            continue
        xy = traj.positions_at([e.t for e in rs])
        res += [abs(e.range - math.dist(p, truth.anchors[e.anchor])) for p, e in zip(xy, rs)]
    if not res:
        return None
    res.sort()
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

