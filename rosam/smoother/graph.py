"""The graph's contents kept as plain records, turned into gtsam factors on demand.

Every factor the smoother adds is also kept here as a small record (not a gtsam object), so
the window can be rebuilt after a solver failure and the final refinement can solve the
whole log in one batch. Key naming: x<i> keyframe poses, l<j> anchors, c<j> calibration
(c0 global; c<j+1> per anchor).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np

from . import factors as F


# gtsam.Symbol layout (char in the top byte, index below), computed here without a call
# into the bindings: these run several times per event.
def X(i: int) -> int:
    return (ord("x") << 56) | i


def L(j: int) -> int:
    return (ord("l") << 56) | j


def C(j: int) -> int:
    return (ord("c") << 56) | j


_INDEX = (1 << 56) - 1


def B(calib_key: int) -> int:
    """The window's bias variable b / s of calibration C(j) (b<j>): its ranges are native
    factors on z / s, the scale s held outside the graph (calibration.py)."""
    return (ord("b") << 56) | (calib_key & _INDEX)


@dataclass(slots=True)
class BetweenRecord:
    i: int
    j: int
    rel: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3)
    # Without odometry: (h, dt1, dt2, sigma_v, sigma_theta), the constant-velocity factor on
    # keyframes h = i - 1, i, j that replaces the between factor (rel, cov: its fallback)
    cv: tuple | None = None

    @property
    def first(self) -> int:
        """The oldest keyframe the record's factor touches."""
        return self.cv[0] if self.cv is not None else self.i


@dataclass(slots=True)
class RangeRecord:
    k: int  # keyframe the range hangs on
    anchor: str
    offset: np.ndarray  # (2,) sensor position in keyframe k's frame at the range's time
    z: float
    sigma: float  # effective sigma (measurement + offset uncertainty)
    t: float
    stated: float | None = None  # the range's own sigma when the source states one
    noise: float | None = None  # else the estimated range noise it was placed with (range_noise.py)
    placed: float | None = None  # a stated sigma times the data's factor on it, when placed


@dataclass(slots=True)
class RobotRangeRecord:
    """A range between two robots: each end on its robot's keyframe at an offset."""

    ka: int
    offset_a: np.ndarray
    kb: int
    offset_b: np.ndarray
    z: float
    sigma: float
    t: float
    noise: object  # its (robust) noise model, made once

    @property
    def first(self) -> int:
        return min(self.ka, self.kb)


def robot_range(rec: RobotRangeRecord):
    return F.robot_range_factor(X(rec.ka), rec.offset_a, X(rec.kb), rec.offset_b, rec.z, rec.noise)


def Y(n: int) -> int:
    """The batch's stand-in for robot-range n's far end (y<n>): robot b's pose moved to its
    sensor (robot_range_native)."""
    return (ord("y") << 56) | n


# How tight the stand-in is held to its pose, as a fraction of the range's own sigma: it moves
# by about TIE**2 sigma per sigma of range residual, far below anything the range resolves,
# and the tie's stiffness (1 / TIE**2 times the range's) is well within double precision.
_TIE = 1e-3


def robot_range_native(rec: RobotRangeRecord, n: int, kf_pose: np.ndarray, values: gtsam.Values) -> list:
    """The range between two robots as native factors, for batches over the whole log: a
    Python CustomFactor costs a callback per factor per linearisation, and inside a solver
    without a Python view of its values (window.Window._make) a copy of every value too. Robot b's sensor becomes a pose of its own,
    Y(n) = X(kb) (+) offset_b, held there by a stiff between factor; the range is gtsam's
    RangeFactorWithTransformPose2 from robot a's sensor to it. The same cost as
    ``robot_range`` up to the tie (see _TIE); ``values`` gets Y(n)'s start."""
    ob = gtsam.Pose2(float(rec.offset_b[0]), float(rec.offset_b[1]), 0.0)
    if not values.exists(Y(n)):
        values.insert(Y(n), gtsam.Pose2(*map(float, kf_pose[rec.kb])).compose(ob))
    tie = gtsam.noiseModel.Diagonal.Sigmas(np.array([_TIE * rec.sigma, _TIE * rec.sigma, _TIE]))
    return [gtsam.BetweenFactorPose2(X(rec.kb), Y(n), ob, tie),
            gtsam.RangeFactorWithTransformPose2(X(rec.ka), Y(n), float(rec.z), rec.noise,
                                                gtsam.Pose2(float(rec.offset_a[0]), float(rec.offset_a[1]), 0.0))]


class NoiseCache:
    """Robust range noise models, shared between factors of (nearly) equal sigma."""

    def __init__(self, kernel: str, k: float):
        self.kernel, self.k = kernel, k
        self._cache: dict[int, object] = {}

    def __call__(self, sigma: float):
        key = int(round(sigma * 1000.0))
        m = self._cache.get(key)
        if m is None:
            m = self._cache[key] = F.range_noise(max(key, 1) / 1000.0, self.kernel, self.k)
        return m

    @staticmethod
    def shared(sigma: np.ndarray) -> np.ndarray:
        """The sigmas the models of ``__call__`` have (1 mm steps, at least 1 mm)."""
        return np.maximum(np.round(np.asarray(sigma, dtype=float) * 1000.0), 1.0) / 1000.0

    def exact(self, sigma: float):
        """A model of exactly ``sigma``, not shared (see alternation.alternating_refine)."""
        return F.range_noise(sigma, self.kernel, self.k)


def range_factor(rec: RangeRecord, anchor_index: int, calib_key: int, noise: NoiseCache):
    return F.calibrated_range_factor(X(rec.k), L(anchor_index), calib_key, rec.offset, rec.z,
                                     noise(rec.sigma))


class Log:
    """The graph's contents as records: the whole log's (for refine, when kept; always during
    start-up, whose batch needs them). ``refine_only``: ranges of anchors that joined after
    their first keyframes were marginalised, which only the whole-log batch can use."""

    def __init__(self, keep: bool):
        self.keep = keep
        self.betweens: list[BetweenRecord] = []
        self.ranges: list[RangeRecord] = []
        self.refine_only: list[RangeRecord] = []
        self.robot_ranges: list[RobotRangeRecord] = []  # several robots: ranges between them

    def all_ranges(self) -> list[RangeRecord]:
        return self.ranges + self.refine_only

    def drop(self) -> None:
        self.betweens, self.ranges, self.refine_only, self.robot_ranges = [], [], [], []


def between(rec: BetweenRecord, lo: int = 0):
    """The record's motion factor; a constant-velocity record whose oldest keyframe is below
    ``lo`` (outside a rebuilt window) falls back to its random-walk between factor."""
    if rec.i == rec.j:  # a robot's first keyframe (robots.py): the prior on its start
        return F.pose_prior(X(rec.j), rec.rel, rec.cov)
    if rec.cv is not None and rec.cv[0] >= lo:
        h, dt1, dt2, sv, sth = rec.cv
        return F.constant_velocity_factor(X(h), X(rec.i), X(rec.j), dt1, dt2, sv, sth)
    return F.between_factor(X(rec.i), X(rec.j), rec.rel, rec.cov)


# LM stops when an iteration lowers the cost by less than this fraction of it, or this much
# (cost units: chi-square / 2, the data's own).
LM_RELATIVE_TOL = 1e-6
LM_ABSOLUTE_TOL = 1e-6


class WorkBudget:
    """Factor linearisations (iterations x factors) a batch may spend: a bound on one call's
    cost that stops at the same point on any machine, where a wall-time deadline stops a slow
    or busy machine earlier and so gives it another result."""

    def __init__(self, linearisations: float, weight: float = 1.0, of: "WorkBudget | None" = None):
        self.left = float(linearisations)
        self._weight, self._of = weight, of

    def spend(self, n: int) -> None:
        if self._of is not None:
            self._of.spend(n * self._weight)
        else:
            self.left -= n

    @property
    def spent(self) -> bool:
        return self._of.spent if self._of is not None else self.left <= 0

    def native(self) -> "WorkBudget":
        """This budget, counted in Python-factor linearisations, spent by a solve of native
        factors: each costs NATIVE_COST of one."""
        return WorkBudget(0.0, NATIVE_COST, self)


# A native factor's linearisation against a Python CustomFactor's (about 0.84 against 13.5 us,
# gtsam 4.3 on x86-64): how a budget in Python-factor linearisations counts native ones.
NATIVE_COST = 1.0 / 16.0


def elimination_order(graph: gtsam.NonlinearFactorGraph) -> gtsam.Ordering:
    """The COLAMD order LM would compute for ``graph`` at every start, computed once for
    solves of graphs of one structure (the same keys in the same factors): the same order,
    so the same solve, without its cost (a third of an LM call over a whole log of tags,
    every range sharing one calibration variable)."""
    return gtsam.Ordering.ColamdNonlinearFactorGraph(graph)


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                        max_iterations: int = 100, deadline: float | None = None,
                        budget: WorkBudget | None = None, order: gtsam.Ordering | None = None) -> gtsam.Values:
    """Batch LM. With ``deadline`` (a time.monotonic() instant) or ``budget`` the iterations
    are driven from here and stop at it, returning the values reached so far: LM never
    increases the error, so an early stop is never worse than ``initial``. (gtsam's optimize()
    has no such limit; from a bad start on a long log one iteration can take seconds.)"""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(LM_RELATIVE_TOL)
    params.setAbsoluteErrorTol(LM_ABSOLUTE_TOL)
    if order is not None:  # elimination_order(graph)
        params.setOrdering(order)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    if deadline is None and budget is None:
        return opt.optimize()
    prev = opt.error()
    upper = params.getlambdaUpperBound()
    size = graph.size()
    while opt.iterations() < max_iterations and (deadline is None or time.monotonic() < deadline) \
            and not (budget is not None and budget.spent):
        # Held while the iteration linearises there: a Python factor is then handed these
        # values, not a copy of them all (window.Window._make says why).
        at = opt.values()  # noqa: F841
        opt.iterate()
        if budget is not None:
            budget.spend(size)
        cur = opt.error()
        if gtsam.checkConvergence(params, prev, cur) or opt.lambda_() >= upper:
            break
        prev = cur
    return opt.values()


def current_values(track, anchors, lo: int, hi: int, bias: bool = False) -> gtsam.Values:
    """Keyframes lo..hi-1, every anchor and calibration at their current estimate; with
    ``bias`` the calibration as the window's bias variables b / s."""
    v = gtsam.Values()
    for i in range(lo, hi):
        v.insert(X(i), gtsam.Pose2(*track.kf_pose[i]))
    for a, j in anchors.index.items():
        v.insert(L(j), anchors.xy[a])
    for ck, c in anchors.calib.items():
        if bias:
            v.insert(B(ck), float(c[1] / c[0]))
        else:
            v.insert(ck, c)
    return v


def adopt(values: gtsam.Values, lo: int, hi: int, track, anchors) -> bool:
    """Take keyframes lo..hi-1, anchors and calibration from a solve, all or nothing: a solve
    with any non-finite value is refused (an estimator never emits NaN). The calibration is
    read from C keys (a batch's (s, b)) or B keys (the window's b / s, at the held scale)."""
    P = gtsam.utilities.extractPose2(values)
    rows = None
    if len(P) != hi - lo or not (values.exists(X(lo)) and values.exists(X(hi - 1))):
        rows = [i for i in range(lo, hi) if values.exists(X(i))]
        P = np.array([[p.x(), p.y(), p.theta()] for p in map(values.atPose2, map(X, rows))]).reshape(-1, 3)
    calib = {}
    n_c = 0
    for ck, c in anchors.calib.items():
        n_c += values.exists(ck)
        if values.exists(ck):  # a batch's (s, b) (an alternation's also holds its b / s keys)
            calib[ck] = np.asarray(values.atVector(ck), dtype=float)
        elif values.exists(B(ck)):  # the window's native ranges: the scale is held outside
            calib[ck] = np.array([c[0], values.atDouble(B(ck)) * c[0]])
    J = len(anchors.index)
    if J > 16:  # one call (it scans every value): the C calibrations (c < l), then l0, l1, ...
        A = gtsam.utilities.extractPoint2(values)[n_c:]
    else:
        A = [values.atPoint2(L(j)) for j in range(J) if values.exists(L(j))]
    if len(A) != J:  # not every anchor in these values
        A = None
    else:
        A = np.asarray(A, dtype=float).reshape(J, 2)
    if not (np.isfinite(P).all() and (A is None or np.isfinite(A).all())
            and all(np.isfinite(c).all() for c in calib.values())):
        return False
    if rows is None:
        track.kf_pose.array()[lo:hi] = P
    else:
        for i, p in zip(rows, P):
            track.kf_pose[i] = p
    xy = anchors.xy
    if A is not None:
        for a, j in anchors.index.items():
            xy[a] = A[j]
    else:
        for a, j in anchors.index.items():
            if values.exists(L(j)):
                xy[a] = np.asarray(values.atPoint2(L(j)), dtype=float)
    anchors.calib.update(calib)
    anchors.changed()
    return True


class RangeFactors:
    """Builds a record's range factor, anchor and calibration keys looked up.

    ``factor``: the window's, gtsam's native RangeFactorWithTransformBias2D on the range
    divided by the current scale, z / s = d + b / s with noise sigma / s and the bias b / s a
    variable: the same robust cost as the calibrated factor for that scale, evaluated in C++
    (no Python callback on the hot path). ``calibrated``: the CustomFactor with (s, b) a
    variable, for the batches whose scale is solved jointly (start-up, the joint refine)."""

    def __init__(self, anchors, kernel: str, k: float):
        self.anchors = anchors
        self.noise = NoiseCache(kernel, k)
        F.robust(gtsam.noiseModel.Isotropic.Sigma(1, 1.0), kernel, k)  # a bad kernel name fails now
        self._pose2 = gtsam.Pose2
        self._native = gtsam.RangeFactorWithTransformBias2D

    def factor(self, rec: RangeRecord):
        a = self.anchors
        ck = a.key(rec.anchor)
        s = a.calib[ck][0]
        return self._native((ord("x") << 56) | rec.k, (ord("l") << 56) | a.index[rec.anchor], B(ck), rec.z / s,
                            self.noise(rec.sigma / s), self._pose2(rec.offset[0], rec.offset[1], 0.0))

    def calibrated(self, rec: RangeRecord):
        a = self.anchors
        return range_factor(rec, a.index[rec.anchor], a.key(rec.anchor), self.noise)


def poses_at(keys, values: gtsam.Values) -> gtsam.Values:
    """The few poses a factor reads, as values of their own: a linear factor keeps a copy of
    the values it is given as its linearisation point, which must not be the whole log's."""
    at = gtsam.Values()
    for k in keys:
        at.insert(k, values.atPose2(k))
    return at


def linearised(factor, keys, values: gtsam.Values) -> gtsam.LinearContainerFactor:
    """A Python factor as gtsam's native linear factor at ``values`` (its exact value and
    Jacobians there, linear in the tangent away from it): for batches over the whole log,
    which re-make it at each new estimate (see motion_graph)."""
    at = poses_at(keys, values)
    return gtsam.LinearContainerFactor(factor.linearize(at), at)


def motion_graph(track, log: Log, anchors, native: gtsam.Values | None = None,
                 linear: list | None = None) -> gtsam.NonlinearFactorGraph:
    """The gauge prior, every odometry factor, the known anchors' priors and the ranges
    between robots: the part of the whole-log graph without a range to an anchor in it.

    ``native``: no Python factor, for batches over the whole log (see robot_range_native): the ranges between robots as native factors (robot_range_native),
    their stand-ins' starts put in these values when missing; the constant-velocity factors
    linearised at these values (``linearised``), exact there, so a batch that re-makes them
    at each new estimate until they agree with the exact cost (refine.py) ends at the exact
    optimum. ``linear`` gets (record, exact factor, keys, its index in the graph) of each of
    those."""
    g = gtsam.NonlinearFactorGraph()
    g.add(F.pose_prior(X(0), track.start, track.start_cov))
    for rec in log.betweens:
        f = between(rec)
        if native is not None and rec.cv is not None and rec.i != rec.j:
            keys = (X(rec.cv[0]), X(rec.i), X(rec.j))
            if linear is not None:
                linear.append((rec, f, keys, g.size()))
            f = linearised(f, keys, native)
        g.add(f)
    for a, (xy, cov) in anchors.prior.items():
        g.add(F.anchor_prior(L(anchors.index[a]), xy, cov))
    for n, rec in enumerate(log.robot_ranges):  # between poses, as odometry is: no anchor, no calibration
        if native is None:
            g.add(robot_range(rec))
        else:
            for f in robot_range_native(rec, n, track.kf_pose, native):
                g.add(f)
    return g


def full_graph(track, log: Log, anchors, ranges: RangeFactors, hold):
    """Every recorded factor of the log and the current values."""
    g = motion_graph(track, log, anchors)
    for ck in anchors.calib:
        g.add(F.calib_prior(ck, np.array([1.0, 0.0]), anchors.calib_prior_cov()))
    for rec in log.all_ranges():
        g.add(ranges.calibrated(rec))
    hold.add_to(g, anchors.calib)  # last: the incremental solver's slots of these are the last ones
    return g, current_values(track, anchors, 0, len(track))
